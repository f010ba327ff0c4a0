/* The robot side of the serial protocol: see link.h and docs/protocol.md section 2. */
#include "link.h"

#ifdef __AVR__
#include <avr/pgmspace.h>
#define ROM_WORD(table, i) pgm_read_word(&(table)[i])
#else
#define PROGMEM
#define ROM_WORD(table, i) ((table)[i])
#endif

/* CRC-16/CCITT-FALSE four bits at a time: crc_nibble[n] is the CRC register's update for the
 * nibble n shifted out of its top (32 bytes in flash, a quarter of the bitwise loop's time). */
static const uint16_t crc_nibble[16] PROGMEM = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50A5, 0x60C6, 0x70E7,
    0x8108, 0x9129, 0xA14A, 0xB16B, 0xC18C, 0xD1AD, 0xE1CE, 0xF1EF,
};

uint16_t crc16(const uint8_t *data, uint8_t len)
{
    uint16_t crc = 0xFFFF;
    while (len--) {
        uint8_t b = *data++;
        crc = (uint16_t)(crc << 4) ^ ROM_WORD(crc_nibble, (crc >> 12) ^ (b >> 4));
        crc = (uint16_t)(crc << 4) ^ ROM_WORD(crc_nibble, (crc >> 12) ^ (b & 0x0F));
    }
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
