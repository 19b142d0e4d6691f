/*
 * The STM32F4 DAQ board: its build options, pins and the interface main.c uses.
 * Every option is a make variable (see the Makefile); the defaults are for the wiring of
 * docs/firmware.md ("The STM32F4 board").
 */
#ifndef PPY_BOARD_H
#define PPY_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "span.h"

#if !defined(BOARD_NUCLEO_F446RE) && !defined(BOARD_STM32F405)
#error "define BOARD_NUCLEO_F446RE or BOARD_STM32F405 (make TARGET=...)"
#endif

/* Clocks: 168 MHz from the PLL on both chips; APB1 42 MHz (its timers 84 MHz), APB2 84 MHz.
 * HSE_HZ: the crystal or the ST-LINK's 8 MHz clock (Nucleo: HSE_BYPASS=1). Without an HSE
 * (it does not start) the PLL runs from the 16 MHz HSI: the same frequencies, 1 % accuracy. */
#ifndef HSE_HZ
#define HSE_HZ 8000000u
#endif
#ifndef HSE_BYPASS
#define HSE_BYPASS 0
#endif
#define HCLK_HZ 168000000u
#define PCLK1_HZ 42000000u
#define PCLK2_HZ 84000000u
#ifdef BOARD_QEMU
/* QEMU does not model the RCC: the core runs at its fixed 168 MHz, and its TIM2 counts at a
 * fixed input clock whatever the prescalers say (TIM_CLK_HZ, measured: docs/firmware.md). */
#ifndef TIM_CLK_HZ
#define TIM_CLK_HZ 1000000000u
#endif
#else
#define TIM_CLK_HZ (2u * PCLK1_HZ) /* APB1 timers run at twice PCLK1 when APB1 is divided */
#endif

/* The host link, USART2 (the Nucleo's ST-LINK virtual COM port): 8N1. 1 Mbaud divides
 * 42 MHz exactly; a 1 kHz stream of 29-byte SAMPLE frames uses 29 % of it. */
#ifndef BAUD
#define BAUD 1000000u
#endif
/* The debug port, USART1 TX (PA9): text lines, never read by ppybench. */
#ifndef DEBUG_BAUD
#define DEBUG_BAUD 115200u
#endif

/* Calibration (docs/firmware.md, "Calibration"): the sensor's zero as the sum of the
 * ADC_OVERSAMPLE conversions, its scale in pm per count of that sum; the DAC code that makes
 * 0 V at the actuator and the stage's output span over the DAC's 4096 codes, µV. */
#define ADC_OVERSAMPLE 16u
#ifndef Y_ZERO_SUM
#define Y_ZERO_SUM 32760
#endif
#ifndef Y_PM_PER_COUNT
#define Y_PM_PER_COUNT 152588u /* a ±5 mm sensor over 16 x 4096 counts */
#endif
#ifndef DAC_ZERO_CODE
#define DAC_ZERO_CODE 2048
#endif
#ifndef DAC_SPAN_UV
#define DAC_SPAN_UV 4000000 /* gain 1.21 around mid-scale: ±2 V over 0 ... 3.3 V */
#endif
#ifndef V_MIN_UV
#define V_MIN_UV (-2000000)
#endif
#ifndef V_MAX_UV
#define V_MAX_UV 2000000
#endif
#ifndef SERIAL
#define SERIAL "PPY-STM32F4"
#endif
/* The power stage (stage.h): on at START once the DAC has held 0 V for STAGE_SETTLE_US; off
 * when streaming has stopped and the DAC has held 0 V for STAGE_OFF_MS (the stage brings the
 * actuator to 0 V first; about one time constant of the trilayer's slow pole, 1/0.558 s). */
#define STAGE_SETTLE_US 1000u
#ifndef STAGE_OFF_MS
#define STAGE_OFF_MS 2000
#endif
#if STAGE_OFF_MS < 0 || STAGE_OFF_MS > 1000000
#error "STAGE_OFF_MS must be 0 ... 1000000 (ms)"
#endif

/* Pins (both targets; on the Nucleo's Arduino header in brackets):
 *   PA2  USART2 TX -> host          PA3  USART2 RX <- host      (ST-LINK VCP)
 *   PA9  USART1 TX, debug text      PA0  ADC1_IN0, sensor       [A0]
 *   PA4  DAC_OUT1, stage input [A2] PA8  stage enable, high = on [D7]
 *   PB5  sensor alarm, low = fault, pulled up [D4]
 *   PA5  LED, on while streaming (the Nucleo's LD2)               [D13] */
#define PIN_ENABLE 8u  /* GPIOA */
#define PIN_LED 5u     /* GPIOA */
#define PIN_ALARM 5u   /* GPIOB */

/* Why the board last reset (RCC_CSR), for the debug port. */
const char *board_reset_cause(void);
/* 1 when the clock runs from the HSE as configured, 0 on the HSI fallback. */
int board_on_hse(void);

void board_init(void);
uint32_t board_micros(void);
int board_rx(uint8_t *byte);
int board_tx(const uint8_t *p, size_t n);
void board_debug(const char *text);
void board_dac_write_uv(int32_t uv);
void board_output_enable(int on);
void board_led(int on);
/* Start the sample timer (the first sample period_us from now) / stop it. */
void board_timer_start(uint32_t period_us);
void board_timer_stop(void);
void board_watchdog_kick(void);
/* 1 while the sensor's alarm input says the reading is invalid. */
int board_sensor_alarm(void);
/* Sleep until an interrupt unless work is already waiting. */
void board_idle(void);

/* Cycle counts of the sample interrupt and of the loop's frame handling (the worst so far). */
uint32_t board_cycles(void);
int board_cycles_from_dwt(void); /* 1: DWT CYCCNT, 0: SysTick (QEMU models no DWT) */
/* The counter's difference around a loop of 2n instructions, the two reads included. */
uint32_t board_cycles_of_loop(uint32_t n);
/* The cycle counter and the sum of every sample interrupt's count, as one pair (span.h): an
 * end of a span of the loop's work, whose net time ppy_span_cycles gives. */
ppy_span_t board_span_now(void);

/* Counters for the debug port's statistics. */
typedef struct {
    uint32_t isr_max_cycles;   /* the sample interrupt, entry to exit (since the last call) */
    uint32_t isr_late_max_us;  /* how late after the timer event it latched (since the last call) */
    uint32_t latch_missed;     /* readings the loop took too late to keep */
    uint32_t rx_overruns;      /* host bytes lost in the USART (ORE) or the RX ring */
    uint32_t rx_line_errors;   /* framing and noise errors */
    uint32_t tx_dropped;       /* bytes of frames dropped for a full TX ring */
    uint32_t adc_faults;       /* ADC overruns and DMA errors */
} board_stats_t;
/* The counters; the two worst cases start again at zero. */
void board_stats(board_stats_t *out);

/* The oldest reading the sample interrupt latched (latch.h): 1 if one was waiting. */
int board_take_sample(uint32_t *t_us, int32_t *y, int *overrange, uint32_t *missed_before);

#endif
