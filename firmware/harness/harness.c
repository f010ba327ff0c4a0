/* omni-harness: the robot's ATmega8 firmware (an .elf) in simavr, in lockstep with the Python
 * simulator (omni_env/firmware_loop.py), which holds the world, the IR sensors, the DC motors
 * and the pose.
 *
 * The harness is a subprocess speaking a small binary protocol on stdin/stdout (little-endian;
 * simavr's own messages go to stderr):
 *
 *   start     harness -> python  u32 magic "OMNH", u32 version, u32 MCU clock [Hz]
 *   'A'       python -> harness  u32 us            advance the MCU by this many microseconds
 *                                f64 enc[3]         encoder positions at the end [counts]
 *                                f32 volts[6][4]    IR pin voltages [V] for the conversions of
 *                                                   each ADC channel in this step, in order
 *                                u16 n, u8 rx[n]    bytes arriving at the UART (from the gate)
 *             harness -> python  u64 cycle          MCU cycles since reset after the step
 *                                u64 busy           cycles the CPU was awake (not sleeping)
 *                                f32 duty[3]        signed PWM duty of each wheel, averaged
 *                                                   over the step (-1..1; voltage = duty * Vs)
 *                                u16 n, u8 tx[n]    bytes the UART sent (to the gate)
 *                                u16 m, u64 at[m]   cycles at which telemetry frames started
 *                                u16 stack          the stack's high-water mark [bytes], by
 *                                                   painting: SRAM above .data and .bss is
 *                                                   filled with 0xA5 at reset, and the lowest
 *                                                   overwritten byte marks the deepest stack
 *   'Q'       python -> harness  quit
 *
 * Over the step the harness moves each encoder linearly from its last position to the new
 * one and drives the quadrature lines (A leads B when counting up) at the interpolated times;
 * it answers each ADC conversion of channel c with the next of the step's four voltages of c
 * (the last one again when the firmware samples more often), and it feeds received bytes to
 * the UART as fast as simavr's UART takes them (115200 baud at the firmware's clock).
 *
 * Debugging: with OMNI_HARNESS_VCD=FILE.vcd in the environment the harness also writes the
 * PWM and direction pins, the encoder lines and the UART bytes as a VCD trace (GTKWave).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_vcd_file.h"

#define VERSION 1
#define N_WHEELS 3
#define N_ADC 6
#define N_SAMPLES 4
#define SLICE_CYCLES 32 /* encoder lines and PWM duty are updated this often (4.3 us) */

/* ATmega8 data-space addresses (I/O address + 0x20) of the registers the harness reads */
#define R_OCR2 0x43
#define R_TCCR2 0x45
#define R_OCR1BL 0x48
#define R_OCR1BH 0x49
#define R_OCR1AL 0x4A
#define R_OCR1AH 0x4B
#define R_TCCR1A 0x4F
#define R_PORTB 0x38
#define COM1A1 7
#define COM1B1 5
#define COM21 5
static const uint8_t dir_bit[N_WHEELS] = {0, 4, 5}; /* PB0, PB4, PB5 */
static const uint8_t enc_pin_a[N_WHEELS] = {2, 4, 6}; /* PD2/PD3, PD4/PD5, PD6/PD7 */

static avr_t *avr;
static FILE *proto_out;
static avr_irq_t *enc_irq[N_WHEELS][2];
static avr_irq_t *adc_irq;
static avr_irq_t *uart_in;

static int64_t enc_count[N_WHEELS]; /* the count the lines show */
static double enc_pos[N_WHEELS];    /* the position at the start of the step [counts] */
static float volts[N_ADC][N_SAMPLES];
static int adc_used[N_ADC];

static uint8_t tx[4096];
static uint16_t n_tx;
static uint64_t marks[256];
static uint16_t n_marks;
static int last_tx_zero = 1;

static uint8_t rx[4096];
static uint16_t n_rx, rx_at;
static int uart_xoff;
static int overrun_reported;

static void die(const char *msg)
{
    fprintf(stderr, "omni-harness: %s\n", msg);
    exit(2);
}

static void read_exact(void *buf, size_t n)
{
    if (fread(buf, 1, n, stdin) != n)
        exit(0); /* the simulator went away */
}

static void uart_out_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    if (last_tx_zero && n_marks < sizeof marks / sizeof marks[0])
        marks[n_marks++] = avr->cycle;
    if (n_tx < sizeof tx)
        tx[n_tx++] = (uint8_t)value;
    last_tx_zero = (value & 0xFF) == 0;
}

static void uart_xon_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    uart_xoff = 0;
}

static void uart_xoff_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)value, (void)param;
    uart_xoff = 1;
}

/* a conversion starts: put the channel's next voltage on its pin (simavr reads it at ADCL) */
static void adc_trigger_cb(avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq, (void)param;
    union {
        avr_adc_mux_t mux;
        uint32_t v;
    } e = {.v = value};
    if (e.mux.kind != ADC_MUX_SINGLE || e.mux.src >= N_ADC)
        return;
    int ch = e.mux.src;
    int k = adc_used[ch] < N_SAMPLES ? adc_used[ch] : N_SAMPLES - 1;
    adc_used[ch]++;
    double mv = volts[ch][k] * 1000.0;
    avr_raise_irq(adc_irq + ch, mv <= 0.0 ? 0 : (uint32_t)lround(mv));
}

static void set_encoder_lines(int w)
{
    static const uint8_t a_of[4] = {0, 1, 1, 0}, b_of[4] = {0, 0, 1, 1};
    int s = (int)(enc_count[w] & 3);
    avr_raise_irq(enc_irq[w][0], a_of[s]);
    avr_raise_irq(enc_irq[w][1], b_of[s]);
}

static double wheel_duty(int w)
{
    const uint8_t *d = avr->data;
    double duty; /* fast PWM: (OCR + 1) / (TOP + 1); Timer1 9-bit, Timer2 8-bit */
    if (w == 0)
        duty = (d[R_TCCR1A] >> COM1A1 & 1) ? (d[R_OCR1AL] + 256 * d[R_OCR1AH] + 1) / 512.0 : 0;
    else if (w == 1)
        duty = (d[R_TCCR1A] >> COM1B1 & 1) ? (d[R_OCR1BL] + 256 * d[R_OCR1BH] + 1) / 512.0 : 0;
    else
        duty = (d[R_TCCR2] >> COM21 & 1) ? (d[R_OCR2] + 1) / 256.0 : 0;
    return (d[R_PORTB] >> dir_bit[w] & 1) ? duty : -duty;
}

static uint64_t busy;
#define SRAM_START 0x60
#define RAMEND 0x45F
#define PAINT 0xA5
static uint16_t static_end; /* first SRAM byte above .data and .bss */

static uint16_t stack_depth(void)
{
    uint16_t a = static_end;
    while (a <= RAMEND && avr->data[a] == PAINT)
        a++;
    return (uint16_t)(RAMEND + 1 - a);
}

/* simavr's default sleep callback waits out the sleep in wall-clock time; the lockstep caller
 * paces the simulation itself, so a sleep just skips the cycles */
static void sleep_skip(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a, (void)how_long;
}

static void advance(uint32_t us, const double target[N_WHEELS])
{
    uint64_t c0 = avr->cycle;
    uint64_t c1 = c0 + (uint64_t)((double)us * avr->frequency / 1e6 + 0.5);
    double duty_int[N_WHEELS] = {0, 0, 0};
    uint64_t last = c0;
    for (;;) {
        uint64_t now = avr->cycle;
        double frac = c1 > c0 ? (double)(now - c0) / (double)(c1 - c0) : 1.0;
        if (frac > 1.0)
            frac = 1.0;
        for (int w = 0; w < N_WHEELS; w++) { /* at most one edge per slice */
            int64_t want = (int64_t)floor(enc_pos[w] + (target[w] - enc_pos[w]) * frac);
            if (want != enc_count[w]) {
                enc_count[w] += want > enc_count[w] ? 1 : -1;
                set_encoder_lines(w);
            }
        }
        if (rx_at < n_rx && !uart_xoff)
            avr_raise_irq(uart_in, rx[rx_at++]);
        if (now >= c1)
            break;
        uint64_t until = now + SLICE_CYCLES < c1 ? now + SLICE_CYCLES : c1;
        double duty[N_WHEELS];
        for (int w = 0; w < N_WHEELS; w++)
            duty[w] = wheel_duty(w);
        while (avr->cycle < until) {
            uint64_t before = avr->cycle;
            int was_running = avr->state == cpu_Running;
            int state = avr_run(avr);
            /* awake: a call that starts and ends running (a call asleep skips to the next
             * timer event; the one that executes SLEEP ends asleep) */
            if (was_running && state == cpu_Running)
                busy += avr->cycle - before;
            if (state == cpu_Done || state == cpu_Crashed)
                die("the firmware stopped (crashed or exited)");
        }
        for (int w = 0; w < N_WHEELS; w++)
            duty_int[w] += duty[w] * (double)(avr->cycle - last);
        last = avr->cycle;
    }
    for (int w = 0; w < N_WHEELS; w++)
        enc_pos[w] = target[w];
    float out_duty[N_WHEELS];
    for (int w = 0; w < N_WHEELS; w++)
        out_duty[w] = (float)(last > c0 ? duty_int[w] / (double)(last - c0) : wheel_duty(w));
    uint64_t cyc = avr->cycle;
    fwrite(&cyc, 8, 1, proto_out);
    fwrite(&busy, 8, 1, proto_out);
    fwrite(out_duty, 4, N_WHEELS, proto_out);
    fwrite(&n_tx, 2, 1, proto_out);
    fwrite(tx, 1, n_tx, proto_out);
    fwrite(&n_marks, 2, 1, proto_out);
    fwrite(marks, 8, n_marks, proto_out);
    uint16_t stack = stack_depth();
    fwrite(&stack, 2, 1, proto_out);
    fflush(proto_out);
    n_tx = 0;
    n_marks = 0;
}

int main(int argc, char **argv)
{
    if (argc != 2 && argc != 3) {
        fprintf(stderr, "usage: omni-harness FIRMWARE.elf [MCU_CLOCK_HZ]\n");
        return 2;
    }
    /* the protocol keeps the real stdout; simavr's chatter on stdout (the .elf loader's
     * lines) goes nowhere, its warnings and errors still reach stderr */
    proto_out = fdopen(dup(1), "wb");
    FILE *null = fopen("/dev/null", "w");
    if (!proto_out || !null)
        die("cannot set up stdout");
    dup2(fileno(null), 1);
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(argv[1], &fw) != 0)
        die("cannot read the firmware .elf");
    /* the MCU and clock the .elf names (its .mmcu section), else the firmware's defaults */
    const char *mcu = fw.mmcu[0] ? fw.mmcu : "atmega8";
    if (strcmp(mcu, "atmega8") != 0)
        die("the firmware is not built for the atmega8");
    uint32_t clock = argc == 3 ? (uint32_t)strtoul(argv[2], NULL, 10)
                     : fw.frequency ? fw.frequency : 7372800;
    avr = avr_make_mcu_by_name(mcu);
    if (!avr)
        die("simavr has no atmega8");
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    static_end = (uint16_t)(SRAM_START + fw.datasize + fw.bsssize);
    for (uint16_t a = static_end; a <= RAMEND; a++)
        avr->data[a] = PAINT;
    avr->frequency = clock;
    avr->log = LOG_WARNING;
    avr->sleep = sleep_skip;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_out_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon_cb, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            uart_xoff_cb, NULL);
    adc_irq = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, 0);
    avr_irq_register_notify(adc_irq + ADC_IRQ_OUT_TRIGGER, adc_trigger_cb, NULL);
    for (int w = 0; w < N_WHEELS; w++) {
        for (int k = 0; k < 2; k++)
            enc_irq[w][k] = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), enc_pin_a[w] + k);
        set_encoder_lines(w);
    }

    static avr_vcd_t vcd;
    const char *vcd_path = getenv("OMNI_HARNESS_VCD");
    if (vcd_path && *vcd_path) {
        if (avr_vcd_init(avr, vcd_path, &vcd, 10000) != 0)
            die("cannot write the VCD trace");
        static const char *pb_names[] = {"dir1", "pwm1", "pwm2", "pwm3", "dir2", "dir3"};
        static const uint8_t pb_pins[] = {0, 1, 2, 3, 4, 5};
        for (int k = 0; k < 6; k++)
            avr_vcd_add_signal(&vcd, avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'),
                                                   pb_pins[k]), 1, pb_names[k]);
        static const char *enc_names[] = {"enc1a", "enc1b", "enc2a", "enc2b", "enc3a", "enc3b"};
        for (int k = 0; k < 6; k++)
            avr_vcd_add_signal(&vcd, enc_irq[k / 2][k % 2], 1, enc_names[k]);
        avr_vcd_add_signal(&vcd, avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'),
                                               UART_IRQ_OUTPUT), 8, "uart_tx");
        avr_vcd_add_signal(&vcd, uart_in, 8, "uart_rx");
        avr_vcd_start(&vcd);
    }

    uint32_t hello[3] = {0x484E4D4F /* "OMNH" */, VERSION, avr->frequency};
    fwrite(hello, 4, 3, proto_out);
    fflush(proto_out);
    for (;;) {
        uint8_t op;
        read_exact(&op, 1);
        if (op == 'Q') {
            if (vcd_path && *vcd_path)
                avr_vcd_close(&vcd);
            return 0;
        }
        if (op != 'A')
            die("unknown request");
        uint32_t us;
        double target[N_WHEELS];
        read_exact(&us, 4);
        read_exact(target, 8 * N_WHEELS);
        read_exact(volts, sizeof volts);
        uint16_t n;
        read_exact(&n, 2);
        static uint8_t in[65535];
        read_exact(in, n);
        /* a pty has no baud rate: what arrives faster than the UART takes it waits here, and
         * beyond the buffer it is lost, as in a real UART's overrun */
        uint16_t keep = n < sizeof rx - n_rx ? n : (uint16_t)(sizeof rx - n_rx);
        if (keep < n && !overrun_reported) {
            fprintf(stderr, "omni-harness: UART overrun, received bytes lost\n");
            overrun_reported = 1;
        }
        memcpy(rx + n_rx, in, keep);
        n_rx += keep;
        memset(adc_used, 0, sizeof adc_used);
        advance(us, target);
        memmove(rx, rx + rx_at, n_rx - rx_at); /* the UART was full: the rest waits */
        n_rx -= rx_at;
        rx_at = 0;
    }
}
