/* omni-nav robot firmware for the ATmega8: the spec is firmware/README.md.
 *
 * Interrupts do the timing, the main loop does the work:
 * - TIMER1_OVF (every 512 cycles, 14.4 kHz, the PWM timer's overflow): decodes the three
 *   quadrature encoders, keeps the millisecond clock and the watchdog (which brakes the wheels
 *   when it trips), starts an ADC burst every 4 ms and flags the 10 ms speed loop and the 40 ms
 *   telemetry period;
 * - ADC: sums one 8-bit sample per channel per burst, channels 0..5 in turn;
 * - USART_RXC / USART_UDRE: byte ring buffers for the command and telemetry frames.
 * The main loop runs the flagged speed loop and period, decodes received frames, then sleeps.
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <stdint.h>

#include "config.h"
#include "link.h"

/* The MCU and its clock in the .elf's ".mmcu" section (not flashed), for simavr: the harness
 * runs the firmware at the clock it was built for. */
#if __has_include(<avr/avr_mcu_section.h>) /* simavr's, via -idirafter /usr/include/simavr */
#include <avr/avr_mcu_section.h>
AVR_MCU(F_CPU, "atmega8");
#endif

/* --- pins (README "pins"): PWM on OC1A, OC1B, OC2; direction high = positive -------------- */
#define DIR_PORT PORTB
#define DIR1 PB0
#define DIR2 PB4
#define DIR3 PB5
static const uint8_t dir_bit[3] = {_BV(DIR1), _BV(DIR2), _BV(DIR3)};
/* encoders on PIND: wheel i has A on PD(2 + 2i), B on PD(3 + 2i) */

/* --- state shared with the interrupts ------------------------------------------------------- */
static volatile uint32_t now_ms;
static volatile int16_t enc_count[3]; /* cumulative, wraps */
static volatile uint8_t loop_due, period_due;
static volatile uint16_t adc_acc[N_ADC]; /* sums of the running period */
/* latched by the timer interrupt at the period boundary, sent by the main loop */
static volatile uint32_t period_ms;
static volatile int16_t period_count[3];
static volatile uint16_t period_adc[N_ADC];
static volatile uint8_t adc_channel = N_ADC; /* N_ADC: no burst running */
/* The watchdog: milliseconds since the last valid command, counted by the timer interrupt up to
 * WATCHDOG_MS + 1 (then it trips); tripped from power-up until the first valid command. */
static volatile uint8_t cmd_age_ms = WATCHDOG_MS + 1, tripped = 1;
static volatile uint8_t enabled; /* by the last valid command; at power-up: motors off */
static volatile uint8_t period_status; /* the status bits, latched at the period boundary */

#define RX_SIZE 64 /* power of two */
#define TX_SIZE 64
static volatile uint8_t rx_buf[RX_SIZE], rx_head, rx_tail;
static volatile uint8_t tx_buf[TX_SIZE], tx_head, tx_tail;

/* Quadrature decoding: index (previous AB << 2 | new AB), B the high bit of a pair as wired
 * (A on the even pin); +1 when A leads B (AB 00 -> 10 -> 11 -> 01 -> 00, i.e. pair values
 * 0 -> 1 -> 3 -> 2 -> 0), 0 for no change or a skipped state (both lines changed). */
static const int8_t quad_step[16] PROGMEM = {0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0};
static uint8_t enc_prev;

/* All three PWM outputs disconnected: the pins go low and the H-bridges brake (0 V across the
 * motors, README "watchdog"). */
static inline void brake_all(void)
{
    TCCR1A &= ~(_BV(COM1A1) | _BV(COM1B1));
    TCCR2 &= ~_BV(COM21);
}

ISR(TIMER1_OVF_vect)
{
    static uint16_t ms_acc;
    static uint8_t ms_in_loop, ms_in_burst, ms_in_period;
    uint8_t pins = PIND & 0xFC; /* the encoder lines only, not RXD/TXD */
    uint8_t prev = enc_prev;
    if (pins != prev) { /* the pairs PD2/3, PD4/5, PD6/7, unrolled (constant shifts) */
        enc_prev = pins;
#define QUAD(shift) ((int8_t)pgm_read_byte(&quad_step[((prev >> ((shift) - 2)) & 0x0C) \
                                                      | ((pins >> (shift)) & 0x03)]))
        enc_count[0] += QUAD(2);
        enc_count[1] += QUAD(4);
        enc_count[2] += QUAD(6);
#undef QUAD
    }
    ms_acc += MS_ACC_STEP;
    if (ms_acc < MS_ACC_WRAP)
        return;
    ms_acc -= MS_ACC_WRAP;
    now_ms++;
    if (cmd_age_ms <= WATCHDOG_MS && ++cmd_age_ms > WATCHDOG_MS) {
        tripped = 1; /* the watchdog: brake now, whatever the main loop is doing */
        brake_all();
    }
    if (++ms_in_period == PERIOD_MS) { /* latch the period's counts and sums exactly here */
        ms_in_period = 0;
        period_ms = now_ms;
        for (uint8_t i = 0; i < 3; i++)
            period_count[i] = enc_count[i];
        for (uint8_t i = 0; i < N_ADC; i++) {
            period_adc[i] = adc_acc[i];
            adc_acc[i] = 0;
        }
        period_status = tripped ? STATUS_WATCHDOG : (enabled ? STATUS_MOTORS_ENABLED : 0);
        period_due = 1;
    }
    if (++ms_in_loop == LOOP_MS) {
        ms_in_loop = 0;
        loop_due = 1;
    }
    if (++ms_in_burst == ADC_BURST_MS) {
        ms_in_burst = 0;
        if (adc_channel == N_ADC) { /* start channel 0; the ADC interrupt walks the rest */
            adc_channel = 0;
            ADMUX = _BV(REFS1) | _BV(REFS0); /* internal 2.56 V reference, channel 0 */
            ADCSRA |= _BV(ADSC);
        }
    }
}

ISR(ADC_vect)
{
    /* eq. 1's 8-bit sample on the 10-bit code: round(255 code / 1023), full scale to full
     * scale (README "ADC"), as (16336 code + 32768) >> 16, equal for every code 0..1023 and
     * without a division (this interrupt must stay shorter than the 512-cycle time base) */
    uint16_t code = ADC; /* ADCL, then ADCH */
    uint8_t sample = (uint8_t)(((uint32_t)code * 16336U + 32768U) >> 16);
    uint8_t ch = adc_channel;
    adc_acc[ch] += sample;
    if (++ch < N_ADC) {
        ADMUX = _BV(REFS1) | _BV(REFS0) | ch;
        ADCSRA |= _BV(ADSC);
    }
    adc_channel = ch;
}

ISR(USART_RXC_vect)
{
    uint8_t b = UDR;
    uint8_t next = (rx_head + 1) & (RX_SIZE - 1);
    if (next != rx_tail) { /* full: the byte is lost, the frame fails its check */
        rx_buf[rx_head] = b;
        rx_head = next;
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSRB &= ~_BV(UDRIE);
        return;
    }
    UDR = tx_buf[tx_tail];
    tx_tail = (tx_tail + 1) & (TX_SIZE - 1);
}

static void uart_send(const uint8_t *data, uint8_t len)
{
    for (uint8_t i = 0; i < len; i++) {
        uint8_t next = (tx_head + 1) & (TX_SIZE - 1);
        while (next == tx_tail) { /* never at 25 Hz: a frame is 2.6 ms of a 40 ms period */
        }
        tx_buf[tx_head] = data[i];
        tx_head = next;
    }
    UCSRB |= _BV(UDRIE);
}

/* --- wheels: PWM and the PI speed loop ------------------------------------------------------ */
/* u in [-255, 255]: duty |u| / 256 of the supply, the sign on the direction pin. Fast PWM's
 * duty is (OCR + 1) / (TOP + 1): Timer1 (TOP 511) takes OCR = 2 |u| - 1, Timer2 (TOP 255)
 * |u| - 1; u = 0 disconnects the output (the pin stays low). */
static void pwm_set(uint8_t wheel, int16_t u)
{
    uint8_t sreg = SREG;
    cli(); /* atomic against the watchdog's brake_all(): a tripped watchdog keeps u = 0 */
    if (tripped)
        u = 0;
    uint8_t duty = (uint8_t)(u < 0 ? -u : u);
    uint8_t ocr = duty ? duty - 1 : 0;
    if (u < 0)
        DIR_PORT &= ~dir_bit[wheel];
    else
        DIR_PORT |= dir_bit[wheel];
    if (wheel == 0) {
        OCR1A = 2 * (uint16_t)ocr + 1;
        TCCR1A = duty ? TCCR1A | _BV(COM1A1) : TCCR1A & ~_BV(COM1A1);
    } else if (wheel == 1) {
        OCR1B = 2 * (uint16_t)ocr + 1;
        TCCR1A = duty ? TCCR1A | _BV(COM1B1) : TCCR1A & ~_BV(COM1B1);
    } else {
        OCR2 = ocr;
        TCCR2 = duty ? TCCR2 | _BV(COM21) : TCCR2 & ~_BV(COM21);
    }
    SREG = sreg;
}

typedef struct {
    int16_t target_mm_s; /* what the command asks [mm/s] */
    int32_t ref_q8;      /* the shaped reference [mm/s, Q8] */
    int32_t tracked_q8;  /* the mean reference of the running tick [counts per tick, Q8] */
    int16_t last_count;
    int32_t integ; /* PI integral [PWM counts, Q16] */
} wheel_t;

static wheel_t wheels[3];

static int16_t clamp16(int32_t v, int16_t lim)
{
    return v > lim ? lim : (v < -lim ? -lim : (int16_t)v);
}

/* mm/s (Q8) to counts per tick (Q8), in range of int32 (README "speed loop") */
static int32_t counts_q8(int32_t mm_s_q8)
{
    return ((mm_s_q8 >> 4) * MM_S_TO_Q8_MUL) >> (MM_S_TO_Q8_SHIFT + 4);
}

static void speed_loop(void)
{
    uint8_t trip = tripped;
    uint8_t on = enabled && !trip;
    for (uint8_t i = 0; i < 3; i++) {
        wheel_t *w = &wheels[i];
        cli();
        int16_t count = enc_count[i];
        sei();
        int16_t meas = count - w->last_count; /* counts in the last 10 ms */
        w->last_count = count;
        /* the reference: the simulator's motor model (omni_env.motors.motor_step), a
         * first-order lag of tau toward the target with the change limited to max_accel;
         * stopping (disabled, stop flag) ramps straight down at max_accel; the watchdog has
         * braked the wheel already and the reference restarts from rest */
        int32_t err = ((int32_t)(on ? w->target_mm_s : 0) << 8) - w->ref_q8;
        int32_t step = on ? (err * LAG_Q10) >> 10 : err;
        if (step == 0)
            step = err; /* under 1/256 mm/s a tick: arrived */
        const int32_t dv_max = (int32_t)ACCEL_STEP_MM_S << 8;
        step = step > dv_max ? dv_max : (step < -dv_max ? -dv_max : step);
        int32_t ref_prev = w->ref_q8;
        w->ref_q8 = trip ? 0 : w->ref_q8 + step;
        if (!on && w->ref_q8 == 0) { /* off and at rest: brake (PWM low), loop reset */
            w->integ = 0;
            w->tracked_q8 = 0;
            pwm_set(i, 0);
            continue;
        }
        /* PI on what the last tick tracked (its mean reference) against what it measured */
        int32_t e = w->tracked_q8 - ((int32_t)meas << 8);
        const int32_t lim = (int32_t)PWM_MAX << 16;
        w->integ += KI_Q8 * e;
        w->integ = w->integ > lim ? lim : (w->integ < -lim ? -lim : w->integ);
        /* feedforward: the DC motor's inverse, the duty that moves the wheel from this tick's
         * reference to the next one's in one tick */
        int32_t v0 = counts_q8(ref_prev), v1 = counts_q8(w->ref_q8);
        int32_t ff = (v1 + (((v1 - v0) * FF_ACC_Q8) >> 8)) * FF_Q8;
        w->tracked_q8 = (v0 + v1) >> 1;
        pwm_set(i, clamp16((ff + KP_Q8 * e + w->integ) >> 16, PWM_MAX));
    }
}

/* --- the 40 ms period: telemetry ------------------------------------------------------------ */
static uint16_t tx_seq;
static int16_t sent_count[3]; /* the encoder counts latched at the previous period */

static void send_telemetry(void)
{
    telemetry_t t;
    t.seq = tx_seq++;
    cli();
    t.t_ms = period_ms;
    for (uint8_t i = 0; i < 3; i++) {
        t.encoders[i] = period_count[i] - sent_count[i];
        sent_count[i] = period_count[i];
    }
    for (uint8_t i = 0; i < N_ADC; i++)
        t.adc[i] = period_adc[i];
    t.status = period_status;
    sei();
    uint8_t wire[MAX_ENCODED + 1];
    uart_send(wire, telemetry_encode(&t, wire));
}

/* --- received frames ----------------------------------------------------------------------- */
static uint8_t chunk[MAX_ENCODED];
static uint8_t chunk_len, chunk_overflow;

static void apply(const command_t *c)
{
    uint8_t on = (c->flags & CMD_ENABLE) && !(c->flags & CMD_STOP);
    cli(); /* one change for the timer interrupt (watchdog, status latch) */
    cmd_age_ms = 0;
    tripped = 0;
    enabled = on;
    sei();
    for (uint8_t i = 0; i < 3; i++)
        wheels[i].target_mm_s = on ? clamp16(c->refs_mm_s[i], MAX_SPEED_MM_S) : 0;
}

static void receive(void)
{
    while (rx_tail != rx_head) {
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (rx_tail + 1) & (RX_SIZE - 1);
        if (b != 0) {
            if (chunk_len < MAX_ENCODED)
                chunk[chunk_len++] = b;
            else
                chunk_overflow = 1; /* too long: dropped at the delimiter */
            continue;
        }
        if (chunk_len && !chunk_overflow) {
            command_t c;
            if (command_parse(chunk, chunk_len, &c) == 1)
                apply(&c);
        }
        chunk_len = 0;
        chunk_overflow = 0;
    }
}

static void hardware_init(void)
{
    DDRB = _BV(PB1) | _BV(PB2) | _BV(PB3) | _BV(DIR1) | _BV(DIR2) | _BV(DIR3);
    PORTD = 0xFC; /* pull-ups on the encoder lines PD2..PD7 */
    /* Timer1: 9-bit fast PWM, no prescaler (14.4 kHz) on OC1A/OC1B; pwm_set connects the
     * outputs */
    TCCR1A = _BV(WGM11);
    TCCR1B = _BV(WGM12) | _BV(CS10);
    TIMSK = _BV(TOIE1); /* its overflow every 512 cycles is the time base */
    /* Timer2: 8-bit fast PWM, no prescaler (28.8 kHz) on OC2 */
    TCCR2 = _BV(WGM21) | _BV(WGM20) | _BV(CS20);
    /* ADC: internal 2.56 V reference, interrupt, prescaler 64 (115.2 kHz, 113 us a sample) */
    ADMUX = _BV(REFS1) | _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1);
    /* USART: 115200 8N1 */
    UBRRH = (uint8_t)(UBRR_VALUE >> 8);
    UBRRL = (uint8_t)UBRR_VALUE;
    UCSRB = _BV(RXEN) | _BV(TXEN) | _BV(RXCIE);
    UCSRC = _BV(URSEL) | _BV(UCSZ1) | _BV(UCSZ0);
    enc_prev = PIND & 0xFC;
    adc_channel = 0; /* the first burst now, so the first period has its 10 samples too */
    ADCSRA |= _BV(ADSC);
}

int main(void)
{
    hardware_init();
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        cli();
        if (!loop_due && !period_due && rx_tail == rx_head) { /* nothing to do: sleep */
            sleep_enable();
            sei();
            sleep_cpu(); /* the next interrupt wakes us */
            sleep_disable();
            continue;
        }
        uint8_t do_loop = loop_due, do_period = period_due;
        loop_due = period_due = 0;
        sei();
        if (do_period) /* first: the frame's start is the period's timing on the wire */
            send_telemetry();
        if (do_loop)
            speed_loop();
        receive();
    }
}
