/* The robot side of the serial protocol: see link.h and docs/protocol.md section 2. */
#include "link.h"

#ifdef __AVR__
#include <avr/pgmspace.h>
#define ROM_WORD(table, i) pgm_read_word(&(table)[i])
#else
#define PROGMEM
#define ROM_WORD(table, i) ((table)[i])
#endif

/* CRC-16/CCITT-FALSE a byte at a time: crc_table[n] is the CRC register's update for the byte
 * n shifted out of its top (512 bytes of flash; the bitwise loop would take ten times longer,
 * and the telemetry frame's CRC sits between the period boundary and its first byte). */
static const uint16_t crc_table[256] PROGMEM = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50A5, 0x60C6, 0x70E7,
    0x8108, 0x9129, 0xA14A, 0xB16B, 0xC18C, 0xD1AD, 0xE1CE, 0xF1EF,
    0x1231, 0x0210, 0x3273, 0x2252, 0x52B5, 0x4294, 0x72F7, 0x62D6,
    0x9339, 0x8318, 0xB37B, 0xA35A, 0xD3BD, 0xC39C, 0xF3FF, 0xE3DE,
    0x2462, 0x3443, 0x0420, 0x1401, 0x64E6, 0x74C7, 0x44A4, 0x5485,
    0xA56A, 0xB54B, 0x8528, 0x9509, 0xE5EE, 0xF5CF, 0xC5AC, 0xD58D,
    0x3653, 0x2672, 0x1611, 0x0630, 0x76D7, 0x66F6, 0x5695, 0x46B4,
    0xB75B, 0xA77A, 0x9719, 0x8738, 0xF7DF, 0xE7FE, 0xD79D, 0xC7BC,
    0x48C4, 0x58E5, 0x6886, 0x78A7, 0x0840, 0x1861, 0x2802, 0x3823,
    0xC9CC, 0xD9ED, 0xE98E, 0xF9AF, 0x8948, 0x9969, 0xA90A, 0xB92B,
    0x5AF5, 0x4AD4, 0x7AB7, 0x6A96, 0x1A71, 0x0A50, 0x3A33, 0x2A12,
    0xDBFD, 0xCBDC, 0xFBBF, 0xEB9E, 0x9B79, 0x8B58, 0xBB3B, 0xAB1A,
    0x6CA6, 0x7C87, 0x4CE4, 0x5CC5, 0x2C22, 0x3C03, 0x0C60, 0x1C41,
    0xEDAE, 0xFD8F, 0xCDEC, 0xDDCD, 0xAD2A, 0xBD0B, 0x8D68, 0x9D49,
    0x7E97, 0x6EB6, 0x5ED5, 0x4EF4, 0x3E13, 0x2E32, 0x1E51, 0x0E70,
    0xFF9F, 0xEFBE, 0xDFDD, 0xCFFC, 0xBF1B, 0xAF3A, 0x9F59, 0x8F78,
    0x9188, 0x81A9, 0xB1CA, 0xA1EB, 0xD10C, 0xC12D, 0xF14E, 0xE16F,
    0x1080, 0x00A1, 0x30C2, 0x20E3, 0x5004, 0x4025, 0x7046, 0x6067,
    0x83B9, 0x9398, 0xA3FB, 0xB3DA, 0xC33D, 0xD31C, 0xE37F, 0xF35E,
    0x02B1, 0x1290, 0x22F3, 0x32D2, 0x4235, 0x5214, 0x6277, 0x7256,
    0xB5EA, 0xA5CB, 0x95A8, 0x8589, 0xF56E, 0xE54F, 0xD52C, 0xC50D,
    0x34E2, 0x24C3, 0x14A0, 0x0481, 0x7466, 0x6447, 0x5424, 0x4405,
    0xA7DB, 0xB7FA, 0x8799, 0x97B8, 0xE75F, 0xF77E, 0xC71D, 0xD73C,
    0x26D3, 0x36F2, 0x0691, 0x16B0, 0x6657, 0x7676, 0x4615, 0x5634,
    0xD94C, 0xC96D, 0xF90E, 0xE92F, 0x99C8, 0x89E9, 0xB98A, 0xA9AB,
    0x5844, 0x4865, 0x7806, 0x6827, 0x18C0, 0x08E1, 0x3882, 0x28A3,
    0xCB7D, 0xDB5C, 0xEB3F, 0xFB1E, 0x8BF9, 0x9BD8, 0xABBB, 0xBB9A,
    0x4A75, 0x5A54, 0x6A37, 0x7A16, 0x0AF1, 0x1AD0, 0x2AB3, 0x3A92,
    0xFD2E, 0xED0F, 0xDD6C, 0xCD4D, 0xBDAA, 0xAD8B, 0x9DE8, 0x8DC9,
    0x7C26, 0x6C07, 0x5C64, 0x4C45, 0x3CA2, 0x2C83, 0x1CE0, 0x0CC1,
    0xEF1F, 0xFF3E, 0xCF5D, 0xDF7C, 0xAF9B, 0xBFBA, 0x8FD9, 0x9FF8,
    0x6E17, 0x7E36, 0x4E55, 0x5E74, 0x2E93, 0x3EB2, 0x0ED1, 0x1EF0,
};

uint16_t crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFF;
    while (len--)
        crc = (uint16_t)(crc << 8) ^ ROM_WORD(crc_table, (uint8_t)(crc >> 8) ^ *data++);
    return crc;
}

uint8_t cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst)
{
    uint8_t code_at = 0, out = 1, code = 1;
    for (uint8_t i = 0; i < len; i++) {
        if (src[i] == 0) { /* close the block: its code is the distance to this zero */
            dst[code_at] = code;
            code_at = out++;
            code = 1;
        } else {
            dst[out++] = src[i];
            code++;
        }
    }
    dst[code_at] = code; /* frames are < 254 bytes: no 0xFF blocks */
    return out;
}

int8_t cobs_decode(uint8_t *buf, uint8_t len)
{
    uint8_t in = 0, out = 0;
    while (in < len) {
        uint8_t code = buf[in++];
        if (code == 0 || in + code - 1 > len)
            return -1;
        for (uint8_t k = 1; k < code; k++)
            buf[out++] = buf[in++];
        if (code != 0xFF && in < len)
            buf[out++] = 0;
    }
    return (int8_t)out;
}

static uint8_t put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    return 2;
}

uint8_t telemetry_encode(const telemetry_t *t, uint8_t *wire)
{
    uint8_t raw[1 + TELEMETRY_PAYLOAD + 2];
    uint8_t n = 0;
    raw[n++] = FRAME_TELEMETRY;
    n += put16(raw + n, t->seq);
    n += put16(raw + n, (uint16_t)t->t_ms);
    n += put16(raw + n, (uint16_t)(t->t_ms >> 16));
    for (uint8_t i = 0; i < 3; i++)
        n += put16(raw + n, (uint16_t)t->encoders[i]);
    for (uint8_t i = 0; i < 6; i++)
        n += put16(raw + n, t->adc[i]);
    raw[n++] = t->status;
    uint16_t crc = crc16(raw, n);
    raw[n++] = (uint8_t)(crc >> 8); /* the CRC big-endian */
    raw[n++] = (uint8_t)crc;
    uint8_t m = cobs_encode(raw, n, wire);
    wire[m++] = 0;
    return m;
}

int8_t command_parse(uint8_t *chunk, uint8_t len, command_t *cmd)
{
    int8_t n = cobs_decode(chunk, len);
    if (n != 1 + COMMAND_PAYLOAD + 2 || chunk[0] != FRAME_COMMAND)
        return -1;
    uint16_t crc = ((uint16_t)chunk[n - 2] << 8) | chunk[n - 1];
    if (crc16(chunk, (uint8_t)(n - 2)) != crc)
        return 0;
    cmd->seq = chunk[1] | ((uint16_t)chunk[2] << 8);
    for (uint8_t i = 0; i < 3; i++)
        cmd->refs_mm_s[i] = (int16_t)(chunk[3 + 2 * i] | ((uint16_t)chunk[4 + 2 * i] << 8));
    cmd->flags = chunk[9];
    return 1;
}
