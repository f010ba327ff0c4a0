/* The robot side of the serial protocol (docs/protocol.md section 2): COBS framing,
 * CRC-16/CCITT-FALSE, the telemetry and command frames. No hardware access: link.c also
 * builds for the host. */
#ifndef OMNI_LINK_H
#define OMNI_LINK_H

#include <stdint.h>

#define FRAME_TELEMETRY 0x54 /* 'T' */
#define FRAME_COMMAND 0x43   /* 'C' */
#define TELEMETRY_PAYLOAD 25
#define COMMAND_PAYLOAD 9
#define MAX_ENCODED 29 /* the largest COBS-encoded frame, without the 0x00 delimiter */

#define STATUS_WATCHDOG 0x01       /* telemetry status bit 0: watchdog tripped */
#define STATUS_MOTORS_ENABLED 0x02 /* telemetry status bit 1: motors enabled */
#define CMD_ENABLE 0x01            /* command flags bit 0 */
#define CMD_STOP 0x02              /* command flags bit 1 */

typedef struct {
    uint16_t seq;
    uint32_t t_ms;
    int16_t encoders[3]; /* increments over the period [counts] */
    uint16_t adc[6];     /* sums of 10 8-bit samples */
    uint8_t status;
} telemetry_t;

typedef struct {
    uint16_t seq;
    int16_t refs_mm_s[3]; /* rim speed references [mm/s] */
    uint8_t flags;
} command_t;

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, no final xor. */
uint16_t crc16(const uint8_t *data, uint8_t len);

/* COBS-encode len bytes of src into dst (len + 1 bytes, no delimiter); returns the length. */
uint8_t cobs_encode(const uint8_t *src, uint8_t len, uint8_t *dst);

/* Decode a COBS chunk (delimiter removed) in place; returns the decoded length or -1. */
int8_t cobs_decode(uint8_t *buf, uint8_t len);

/* The telemetry frame on the wire: COBS(type | payload | CRC big-endian) 0x00 (30 bytes). */
uint8_t telemetry_encode(const telemetry_t *t, uint8_t *wire);

/* Parse a received chunk (COBS, without its 0x00) into *cmd: 1 = valid command, 0 = CRC error,
 * -1 = anything else (bad COBS, wrong length or type). The chunk buffer is overwritten. */
int8_t command_parse(uint8_t *chunk, uint8_t len, command_t *cmd);

#endif
