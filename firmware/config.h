/* Constants of the omni3 robot's firmware (ATmega8), derived in firmware/README.md.
 *
 * The robot values come from worlds/robots/omni3.xml (tests/test_firmware.py checks every one
 * against the loaded robot file): wheel radius 0.04 m, 1000 encoder counts per wheel turn,
 * 10 ms speed loop, 40 ms control period, rim speed limit 1 m/s, acceleration limit 4 m/s^2,
 * closed-loop time constant 30 ms, and SimTwo Omni3's DC motor: 12 V supply, ri 0.3 ohm,
 * ki 0.024 N m/A, gear 12, with 2e-3 kg m^2 at the wheel axle.
 */
#ifndef OMNI_CONFIG_H
#define OMNI_CONFIG_H

/* 7.3728 MHz crystal: 115200 baud is exact (UBRR = 3, 0.0 % error), unlike 8 MHz (-3.5 %). */
#ifndef F_CPU
#define F_CPU 7372800UL
#endif /* F_CPU */
#define BAUD 115200UL
#define UBRR_VALUE (F_CPU / (16UL * BAUD) - 1UL) /* 3 */

/* Time base: Timer1 (9-bit fast PWM) overflows every 512 cycles (14.4 kHz). One millisecond
 * is 7372.8 cycles: the tick adds 5 * 512 = 2560 to an accumulator and a millisecond passes
 * every 5 * 7372.8 = 36864, so t_ms never drifts from the crystal. */
#define TICK_CYCLES 512U
#define MS_ACC_STEP (5U * TICK_CYCLES)          /* 2560 */
#define MS_ACC_WRAP ((uint16_t)(5UL * F_CPU / 1000UL)) /* 36864 */

#define PERIOD_MS 40U   /* telemetry period (robot <control period="0.04">) */
#define LOOP_MS 10U     /* speed loop period (<motor loop_dt="0.01">) */
#define ADC_BURST_MS 4U /* one sample of each of the 6 channels every 4 ms: 10 per period */
#define ADC_SAMPLES (PERIOD_MS / ADC_BURST_MS) /* 10 (<adc samples="10">) */
#define N_ADC 6
/* The watchdog: no valid command for more than WATCHDOG_MS (checked every millisecond) trips
 * it, and the H-bridges brake at once (0 V on the motors, no ramp). 1.5 control periods: one
 * command may come up to 20 ms late. Braked, a wheel slows with tau_m = 7.234 ms (below): from
 * the 1 m/s limit to 2 cm/s in tau_m ln 50 = 28.3 ms, so the wheels are stopped at most
 * 61 + 28.3 = 89.3 ms after the last command (README "watchdog"). */
#define WATCHDOG_MS 60U
#if WATCHDOG_MS >= 255
#error "WATCHDOG_MS must fit the 8-bit command age counter"
#endif

/* Speeds inside the loop are Q8 encoder counts per 10 ms tick. One count is 2 pi 0.04 m / 1000
 * = 0.2513 mm of rim, so 1 mm/s = 0.01 / 0.2513e-3 = 0.0397887 counts per tick = 10.18592 Q8:
 * ref_q8 = ref_mm_s * 20861 >> 11 (10.18604, 1.2e-5 relative error). */
#define MM_S_TO_Q8_MUL 20861L
#define MM_S_TO_Q8_SHIFT 11
#define MAX_SPEED_MM_S 1000    /* <motor max_speed="1"> */
#define ACCEL_STEP_MM_S 40     /* <motor max_accel="4">: 4 m/s^2 * 10 ms */

/* The wheel's DC motor is K / (tau_m s + 1) from PWM counts (duty u / 256) to encoder counts
 * per tick: K = 1.6667 m/s / 256 * 39.7887 counts per tick per m/s = 0.259041 and
 * tau_m = J ri / (ki gear)^2 = 7.234 ms (README "speed loop").
 * Reference shaping, the simulator's motor model: each tick the reference moves by
 * 1 - exp(-10 ms / 30 ms) = 0.28347 of its distance to the target (Q10: 290), at most
 * ACCEL_STEP_MM_S. Feedforward, the motor's inverse over one tick: duty = (v1 + (v1 - v0)
 * d / (1 - d)) / K with d = exp(-10 ms / tau_m) = 0.25098: d / (1 - d) = 0.33507 (Q8: 86),
 * 1 / K = 3.86039 (Q8: 988). PI on what is left, by pole-zero cancellation for a closed loop
 * of tau_cl = 30 ms: Kp = tau_m / (K tau_cl) = 0.93084 (Q8: 238), Ki = Kp 10 ms / tau_m =
 * 1.28680 (Q8: 329). */
#define LAG_Q10 290L
#define FF_ACC_Q8 86L
#define FF_Q8 988L
#define KP_Q8 238L
#define KI_Q8 329L
#define PWM_MAX 255

#endif /* OMNI_CONFIG_H */
