/*
 * The STM32F4 DAQ board: its build options, pins and the interface main.c uses.
 * Every option is a make variable (see the Makefile); the defaults are for the wiring of
 * docs/firmware.md ("The STM32F4 board").
 */
#ifndef PPY_BOARD_H
#define PPY_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "calrec.h"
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

/* The output stage (docs/firmware.md, "Output stage"; docs/rig/): PA4's DAC with its output
 * buffer off (dac.h) into U4B, a rail-to-rail follower on 3V3, then a difference amplifier
 * V_out = (R2/R1)·(V_buf − VDDA/2), its reference a divider of VDDA itself, so code 2048 is
 * 0 V whatever VDDA is. The follower's output cannot leave its rails, 0 ... 3V3 (which is
 * VDDA), whatever the DAC, the pin or the firmware does (a crash at any code, PA4 floating in
 * reset); the gain is chosen so that neither rail gives more than ±1.6 V at the actuator with
 * VDDA at the F4's highest operating 3.6 V, whatever regulator feeds it, and the worst
 * documented parts (checked below). */
#define STAGE_R1_OHM 11000 /* 0.1 % */
#define STAGE_R2_OHM 9530  /* 0.1 %; R2' on +In the same */
#define STAGE_VDDA_NOM_MV 3300
#define STAGE_VDDA_MAX_MV 3600   /* the STM32F4's highest operating VDD and VDDA */
#define STAGE_RES_WORST_PPM 5000 /* R1, R2, R2' and the divider at 0.1 %, their worst corner:
                                  * +0.46 % (.ci/rig-check.awk tries every corner) */
#define STAGE_VOS_MAX_UV 12000   /* OPA548: 10 mV at 25 °C, 30 µV/°C up to 85 °C */
#define STAGE_IOS_MAX_NA 50      /* OPA548; the two inputs see equal resistances */
#define STAGE_SAFE_UV 1600000    /* the host's default guard; damage above 1.5 V sustained */
/* The worst |V_out| with the follower at a rail: G·VDDA_max/2 with the resistors at their
 * worst corner, the op-amp's offset voltage through its noise gain 1 + G and its offset
 * current through R2 (each term truncated by under 1 µV, against a 10 mV margin). */
#define STAGE_ABS_MAX_UV                                                                       \
    ((STAGE_R2_OHM * 1000LL * STAGE_VDDA_MAX_MV / 2 / STAGE_R1_OHM) *                          \
         (1000000LL + STAGE_RES_WORST_PPM) / 1000000LL +                                       \
     STAGE_VOS_MAX_UV * (STAGE_R1_OHM + STAGE_R2_OHM) * 1LL / STAGE_R1_OHM +                   \
     STAGE_IOS_MAX_NA * STAGE_R2_OHM * 1LL / 1000)
#if STAGE_ABS_MAX_UV > STAGE_SAFE_UV
#error "the stage's gain can put more than 1.6 V on the actuator: see docs/firmware.md"
#endif
/* The stage's output over the DAC's 4096 codes at VDDA 3.3 V, µV (DAC_SPAN_UV's default), and
 * the ±3 % a calibrated span may differ by (VDDA within 2 %, the gain within 0.5 %). */
#define STAGE_SPAN_UV (STAGE_R2_OHM * 1000LL * STAGE_VDDA_NOM_MV / STAGE_R1_OHM)
#define STAGE_SPAN_MIN_UV (STAGE_SPAN_UV * 97 / 100)
#define STAGE_SPAN_MAX_UV (STAGE_SPAN_UV * 103 / 100)
/* The DAC unbuffered swings 0 ... VREF+ − 1 LSB (the F4 datasheets' DAC_OUT, buffer off), its
 * resistor string linear to the rails; the follower reaches 25 mV from its rails into 10 kΩ
 * and keeps its loop gain to STAGE_RAIL_MARGIN_MV, twice that. The codes within it of either
 * rail at 3.3 V, rounded inwards: 63 ... 4033, 1985 either side of 2048. (Buffered, the F4's
 * own buffer reached only 0.2 ... VDDA − 0.2 V: 249 ... 3847.) Nothing outside is written. */
#define STAGE_RAIL_MARGIN_MV 50
#define DAC_CODE_MIN                                                                           \
    ((STAGE_RAIL_MARGIN_MV * 4096 + STAGE_VDDA_NOM_MV - 1) / STAGE_VDDA_NOM_MV)
#define DAC_CODE_MAX (4096 - DAC_CODE_MIN)
#if DAC_CODE_MIN < 1 || DAC_CODE_MAX > 4095 || DAC_CODE_MAX - 2048 != 2048 - DAC_CODE_MIN
#error "the DAC's codes must lie inside 1 ... 4095, symmetric about 2048"
#endif

/* Calibration (docs/firmware.md, "Calibration"): the sensor's zero as the sum of the
 * ADC_OVERSAMPLE conversions, its scale in pm per count of that sum; the DAC code that makes
 * 0 V at the actuator and the stage's output span over the DAC's 4096 codes, µV. */
#define ADC_OVERSAMPLE 16u
/* The sensor's front end (docs/firmware.md, "Analog front end"), SENSOR_INPUT=1: ±10 V through
 * 64.9k / 20.0k to 3.3 V / 28.7k (0.109 ... 3.183 V); 2: 0-10 V through 22.1k over 10.0k
 * (0 ... 3.115 V); 3: 4-20 mA into 150 Ω (0.60 ... 3.00 V). Each one's window, in codes of one
 * conversion: FE_RAIL_MARGIN codes from either rail (the MCP6002 buffer swings to 25 mV of its
 * rails, 31 codes: a rail-to-rail buffer rarely reads exactly 0 or 4095), the 0-10 V sensor's
 * 10.2 V, the loop's 20.5 mA; and the 4-20 mA loop's open wire, an average below 3.8 mA (NAMUR
 * NE 43's lowest live signal). The defaults of Y_ZERO_SUM and Y_PM_PER_COUNT are each network's
 * for a sensor of 10 mm over its output span, its zero at mid-span (docs/firmware.md's table). */
#ifndef SENSOR_INPUT
#define SENSOR_INPUT 1
#endif
#define FE_RAIL_MARGIN 40
#if SENSOR_INPUT == 1
#define FE_CODE_LO FE_RAIL_MARGIN
#define FE_CODE_HI (4095 - FE_RAIL_MARGIN)
#define FE_OPEN_BELOW_SUM 0u /* an open ±10 V input reads mid-scale: the alarm's interlock */
#define Y_ZERO_SUM_DEFAULT 32686
#define Y_PM_PER_COUNT_DEFAULT 163810u
#elif SENSOR_INPUT == 2
#define FE_CODE_LO FE_RAIL_MARGIN
#define FE_CODE_HI 3944 /* 10.2 V */
#define FE_OPEN_BELOW_SUM 0u
#define Y_ZERO_SUM_DEFAULT 30934
#define Y_PM_PER_COUNT_DEFAULT 161636u
#elif SENSOR_INPUT == 3
#define FE_CODE_LO 708  /* 3.8 mA */
#define FE_CODE_HI 3816 /* 20.5 mA */
#define FE_OPEN_BELOW_SUM (16u * 708u)
#define Y_ZERO_SUM_DEFAULT 35747
#define Y_PM_PER_COUNT_DEFAULT 209808u
#else
#error "SENSOR_INPUT must be 1 (±10 V), 2 (0-10 V) or 3 (4-20 mA)"
#endif
#ifndef Y_ZERO_SUM
#define Y_ZERO_SUM Y_ZERO_SUM_DEFAULT
#endif
#ifndef Y_PM_PER_COUNT
#define Y_PM_PER_COUNT Y_PM_PER_COUNT_DEFAULT
#endif
#ifndef DAC_ZERO_CODE
#define DAC_ZERO_CODE 2048
#endif
#ifndef DAC_SPAN_UV
#define DAC_SPAN_UV 2859000 /* STAGE_SPAN_UV: gain 9.53/11.0 over 0 ... 3.3 V */
#endif
/* Each calibration value's bounds, as macros: the build's #error checks below and the boot's
 * check of a record stored on the board (calrec.h, board.c) apply the same figures. */
#define CAL_Y_ZERO_SUM_MIN 0
#define CAL_Y_ZERO_SUM_MAX (16 * 4095) /* a sum of 16 12-bit conversions */
#define CAL_Y_PM_PER_COUNT_MIN 1
#define CAL_Y_PM_PER_COUNT_MAX 100000000 /* 0.1 mm a count of the 16-conversion sum */
/* The divider reference makes the zero 2048 within the offsets (the OPA548's and the follower's:
 * about 56 codes at worst): a trim of more than 64 codes (45 mV at 698 µV a code) is a wrong
 * stage or a typo, not a calibration. */
#define CAL_DAC_ZERO_CODE_MIN (2048 - 64)
#define CAL_DAC_ZERO_CODE_MAX (2048 + 64)
/* 0.1 % resistors and VDDA within 2 % keep the span within 3 % of STAGE_SPAN_UV. */
#define CAL_DAC_SPAN_UV_MIN STAGE_SPAN_MIN_UV
#define CAL_DAC_SPAN_UV_MAX STAGE_SPAN_MAX_UV
#if Y_ZERO_SUM < CAL_Y_ZERO_SUM_MIN || Y_ZERO_SUM > CAL_Y_ZERO_SUM_MAX
#error "Y_ZERO_SUM is a sum of 16 12-bit conversions: 0 ... 65520"
#endif
#if Y_PM_PER_COUNT < CAL_Y_PM_PER_COUNT_MIN || Y_PM_PER_COUNT > CAL_Y_PM_PER_COUNT_MAX
#error "Y_PM_PER_COUNT must be 1 ... 100000000 pm (0.1 mm) a count of the 16-conversion sum"
#endif
#if DAC_ZERO_CODE < CAL_DAC_ZERO_CODE_MIN || DAC_ZERO_CODE > CAL_DAC_ZERO_CODE_MAX
#error "DAC_ZERO_CODE must be within 64 codes of 2048 (1984 ... 2112)"
#endif
#if DAC_SPAN_UV < CAL_DAC_SPAN_UV_MIN || DAC_SPAN_UV > CAL_DAC_SPAN_UV_MAX
#error "DAC_SPAN_UV must be 2773230 ... 2944770 (the stage's 2.859 V over 4096 codes, within 3 %)"
#endif
/* The range the stage really reaches: the follower's codes through the calibrated stage,
 * rounded inwards; the default range and the ID frame's are it, never wider than ±1.6 V. */
#define V_REACH_MIN_UV ((DAC_CODE_MIN - DAC_ZERO_CODE) * 1LL * DAC_SPAN_UV / 4096)
#define V_REACH_MAX_UV ((DAC_CODE_MAX - DAC_ZERO_CODE) * 1LL * DAC_SPAN_UV / 4096)
/* V_RANGE_SET: the build narrowed the range (V_MIN_UV or V_MAX_UV given); otherwise the range
 * is the reach, and board.c computes it again at boot from the calibration in force. */
#if defined(V_MIN_UV) || defined(V_MAX_UV)
#define V_RANGE_SET 1
#else
#define V_RANGE_SET 0
#endif
#ifndef V_MIN_UV
#define V_MIN_UV (V_REACH_MIN_UV < -STAGE_SAFE_UV ? -STAGE_SAFE_UV : V_REACH_MIN_UV)
#endif
#ifndef V_MAX_UV
#define V_MAX_UV (V_REACH_MAX_UV > STAGE_SAFE_UV ? STAGE_SAFE_UV : V_REACH_MAX_UV)
#endif
#if V_MIN_UV < -STAGE_SAFE_UV || V_MAX_UV > STAGE_SAFE_UV
#error "V_MIN_UV / V_MAX_UV wider than ±1.6 V, more than the actuator can safely be given"
#endif
#if V_MIN_UV < V_REACH_MIN_UV || V_MAX_UV > V_REACH_MAX_UV
#error "V_MIN_UV / V_MAX_UV wider than the stage reaches with the DAC's codes (DAC_CODE_MIN ... MAX)"
#endif
#if V_MIN_UV > 0 || V_MAX_UV <= 0
#error "the range must contain 0 V with V_MIN_UV < V_MAX_UV (protocol: the ID frame)"
#endif
/* The output sense in the calibration record's units (docs/protocol.md §15.1): each channel's
 * raw reading on the scale of a sum of 16 conversions, its zero in those counts and its scale
 * in nV (nA) a count, from the sense block's one-conversion zero codes and spans (below;
 * ADC2 converts both pins, 8 conversions each at the sensor's timer event, scaled by 2). */
#define VSENSE_OF_CODE(c) (16 * (c))
#define VSENSE_NV_OF_SPAN(uv) ((uv) * 1000LL / 65536)
#define VSENSE_ZERO_DEFAULT VSENSE_OF_CODE(SENSE_V_ZERO_CODE)
#define VSENSE_NV_PER_COUNT_DEFAULT ((uint32_t)VSENSE_NV_OF_SPAN(SENSE_V_SPAN_UV))
#define ISENSE_ZERO_DEFAULT VSENSE_OF_CODE(SENSE_I_ZERO_CODE)
#define ISENSE_NA_PER_COUNT_DEFAULT ((uint32_t)VSENSE_NV_OF_SPAN(SENSE_I_SPAN_UA))
/* The build's calibration record (stamp 0): a ppy_cal_record_t initializer, the values in force
 * when the flash holds no valid record. */
#define CAL_BUILD_RECORD                                                                       \
    {0, Y_ZERO_SUM, Y_PM_PER_COUNT, DAC_ZERO_CODE, DAC_SPAN_UV, VSENSE_ZERO_DEFAULT,              \
     VSENSE_NV_PER_COUNT_DEFAULT, ISENSE_ZERO_DEFAULT, ISENSE_NA_PER_COUNT_DEFAULT}
#define CAL_VSENSE_ZERO_MIN VSENSE_OF_CODE(SENSE_V_ZERO_CODE_MIN)
#define CAL_VSENSE_ZERO_MAX VSENSE_OF_CODE(SENSE_V_ZERO_CODE_MAX)
#define CAL_VSENSE_NV_PER_COUNT_MIN VSENSE_NV_OF_SPAN(SENSE_V_SPAN_UV_MIN)
#define CAL_VSENSE_NV_PER_COUNT_MAX (VSENSE_NV_OF_SPAN(SENSE_V_SPAN_UV_MAX) + 1)
#define CAL_ISENSE_ZERO_MIN VSENSE_OF_CODE(SENSE_I_ZERO_CODE_MIN)
#define CAL_ISENSE_ZERO_MAX VSENSE_OF_CODE(SENSE_I_ZERO_CODE_MAX)
#define CAL_ISENSE_NA_PER_COUNT_MIN VSENSE_NV_OF_SPAN(SENSE_I_SPAN_UA_MIN)
#define CAL_ISENSE_NA_PER_COUNT_MAX (VSENSE_NV_OF_SPAN(SENSE_I_SPAN_UA_MAX) + 1)
/* A sense conversion within this of a rail: V_OVERRANGE / I_OVERRANGE (SENSE's flags). */
#define SENSE_RAIL_MARGIN FE_RAIL_MARGIN
/* The output-stage check (main.c): the stage's output as sensed (V_act + I·R7) against what
 * the board drives; beyond SENSE_FAULT_MARGIN_UV for SENSE_FAULT_US on every sample in
 * between is a stage that does not do what it is told: SENSOR_FAULT, detail 5, 0 V, stage off.
 * The margin covers the sense's own error (two 0.1 % networks, 2 % of VDDA on the span: 28 mV
 * at 1.39 V, a few codes of offset) and the DAC's; the time, the stage's settling into the
 * actuator's capacitance through R7 and one sample's latency of the command. */
#ifndef SENSE_FAULT_MARGIN_UV
#define SENSE_FAULT_MARGIN_UV 150000
#endif
#ifndef SENSE_FAULT_US
#define SENSE_FAULT_US 20000u
#endif
#if SENSE_FAULT_MARGIN_UV < 50000 || SENSE_FAULT_MARGIN_UV > 500000
#error "SENSE_FAULT_MARGIN_UV must be 50000 ... 500000 (µV)"
#endif

#ifndef SERIAL
#define SERIAL "PPY-STM32F4"
#endif
/* A sample's instant is the midpoint of its burst of ADC_OVERSAMPLE conversions: 16 x (56 +
 * 12) ADC clocks at 21 MHz = 51.8 us, so 26 us after the timer event the latch stamps. The
 * device time of SAMPLE counts from sample 0, so the constant offset cancels there; it counts
 * in the sample-to-output latency (main.c). The loop-back build's model is read at the event. */
#ifdef BOARD_LOOPBACK
#define SAMPLE_MIDPOINT_US 0u
#else
#define SAMPLE_MIDPOINT_US 26u
#endif

/* The power stage (stage.h): on at START once the DAC has held 0 V for STAGE_SETTLE_US; off
 * when streaming has stopped and the DAC has held 0 V for STAGE_OFF_MS (the stage brings the
 * actuator to 0 V first; about one time constant of the trilayer's slow pole, 1/0.558 s). */
#define STAGE_SETTLE_US 1000u
/* The normally-closed shunt across the actuator opens with the enable: the relay's operate
 * time (G6K: 3 ms at most) and its bounce; the DAC holds 0 V until then (stage.h). */
#ifndef SHUNT_OPEN_US
#define SHUNT_OPEN_US 4000
#endif
#if SHUNT_OPEN_US < 0 || SHUNT_OPEN_US > 20000
#error "SHUNT_OPEN_US must be 0 ... 20000 (µs)"
#endif
#ifndef STAGE_OFF_MS
#define STAGE_OFF_MS 2000
#endif
#if STAGE_OFF_MS < 0 || STAGE_OFF_MS > 1000000
#error "STAGE_OFF_MS must be 0 ... 1000000 (ms)"
#endif

/* ---- The output sense (docs/firmware.md, "Output sense"; docs/rig/): the scaling of the
 * channels that read back what the actuator gets, for the firmware that samples them.
 *   voltage: ACT+ through R20 / R21 (20.0k / 20.0k to 3V3) into U5A's follower, PA1 (ADC1_IN1,
 *     [A1, CN8.2]): node = VDDA/2 + V_act/2, V_act = (code − 2048) · 2 · VDDA / 4096.
 *   current: the drop across R7 (1 Ω, U1's output to ACT+) through U5B's difference amplifier,
 *     gain 10 around VDDA/2, into PB0 (ADC1_IN8, [A3, CN8.4]): I = (code − zero) · VDDA / 4096
 *     / (10 × 1 Ω), positive out of the stage into the actuator.
 * Each as a span over the ADC's 4096 codes of one conversion (like DAC_SPAN_UV) and the code
 * of one conversion at zero: a reading of N conversions summed is (sum − N·zero) · span /
 * (4096·N). The defaults are the netlist's nominal values (.ci/rig-check.awk recomputes them);
 * a calibration replaces them within the bounds below, which are the parts' tolerances. */
#define SENSE_V_GPIO_PIN 1u /* GPIOA */
#define SENSE_V_ADC_CHANNEL 1u
#define SENSE_I_GPIO_PIN 0u /* GPIOB */
#define SENSE_I_ADC_CHANNEL 8u
#ifndef SENSE_V_SPAN_UV
#define SENSE_V_SPAN_UV 6600000 /* 2 × 3.3 V: 1611.33 µV a code */
#endif
#ifndef SENSE_V_ZERO_CODE
#define SENSE_V_ZERO_CODE 2048 /* VDDA/2: ratiometric, VDDA cancels */
#endif
#ifndef SENSE_I_SPAN_UA
#define SENSE_I_SPAN_UA 329893 /* 3.3 V / 10.0032 V/A: 80.54 µA a code */
#endif
#ifndef SENSE_I_ZERO_CODE
#define SENSE_I_ZERO_CODE 2034 /* 1.6387 V: R26 is 9.53k where 9.524k is exact */
#endif
/* The same scales a code of one conversion, nV and nA (truncated; the spans are exact). */
#define SENSE_V_NV_PER_COUNT (SENSE_V_SPAN_UV * 1000LL / 4096)
#define SENSE_I_NA_PER_COUNT (SENSE_I_SPAN_UA * 1000LL / 4096)
/* Voltage: 0.1 % resistors and U5A's 4.5 mV put the zero within 8 codes of 2048, VDDA within
 * 2 % the span within 2.2 %. Current: U5B's 4.5 mV through its noise gain of 21 and the
 * divider's 0.1 % through the gain of 10 move the zero by up to 202 codes, R7's 1 %, VDDA's
 * 2 % and the gain's 0.1 % the span by 3.2 %. More than the bounds is a wrong part or a typo. */
/* (Named, for the boot's check of a stored record too: board_cal_bounds.) */
#define SENSE_V_ZERO_CODE_MIN (2048 - 32)
#define SENSE_V_ZERO_CODE_MAX (2048 + 32)
#define SENSE_V_SPAN_UV_MIN 6402000
#define SENSE_V_SPAN_UV_MAX 6798000
#define SENSE_I_ZERO_CODE_MIN (2048 - 256)
#define SENSE_I_ZERO_CODE_MAX (2048 + 256)
#define SENSE_I_SPAN_UA_MIN 313398
#define SENSE_I_SPAN_UA_MAX 346388
#if SENSE_V_ZERO_CODE < SENSE_V_ZERO_CODE_MIN || SENSE_V_ZERO_CODE > SENSE_V_ZERO_CODE_MAX
#error "SENSE_V_ZERO_CODE must be within 32 codes of 2048 (2016 ... 2080)"
#endif
#if SENSE_V_SPAN_UV < SENSE_V_SPAN_UV_MIN || SENSE_V_SPAN_UV > SENSE_V_SPAN_UV_MAX
#error "SENSE_V_SPAN_UV must be 6402000 ... 6798000 (2 x 3.3 V over 4096 codes, within 3 %)"
#endif
#if SENSE_I_ZERO_CODE < SENSE_I_ZERO_CODE_MIN || SENSE_I_ZERO_CODE > SENSE_I_ZERO_CODE_MAX
#error "SENSE_I_ZERO_CODE must be within 256 codes of 2048 (1792 ... 2304)"
#endif
#if SENSE_I_SPAN_UA < SENSE_I_SPAN_UA_MIN || SENSE_I_SPAN_UA > SENSE_I_SPAN_UA_MAX
#error "SENSE_I_SPAN_UA must be 313398 ... 346388 (330 mA over 4096 codes, within 5 %)"
#endif

/* Pins (both targets; on the Nucleo's Arduino header in brackets):
 *   PA2  USART2 TX -> host          PA3  USART2 RX <- host      (ST-LINK VCP)
 *   PA9  USART1 TX, debug text      PA0  ADC1_IN0, sensor       [A0]
 *   PA4  DAC_OUT1, stage input [A2] PA8  stage enable, high = on [D7]
 *   PB5  sensor alarm, high = sensor OK, pulled down: unwired reads as a fault [D4]
 *   PA5  LED, on while streaming (the Nucleo's LD2)               [D13] */
#define PIN_ENABLE 8u  /* GPIOA */
#define PIN_LED 5u     /* GPIOA */
#define PIN_ALARM 5u   /* GPIOB */

/* The calibration stored on the board (calrec.h; docs/firmware.md, "Calibration stored on
 * the board"): a flash sector the image never reaches (the linker scripts stop short of it).
 * QEMU's netduinoplus2 maps the flash as ROM and models no flash interface, so the QEMU build
 * keeps its records in RAM that a reset leaves alone (.noinit): they survive a reset, not a
 * power cycle. */
#if defined(BOARD_QEMU)
#define CAL_SECTOR_BYTES 1024u /* 16 records: the erase of a full sector is reached in tests */
#elif defined(BOARD_NUCLEO_F446RE)
#define CAL_SECTOR_ADDR 0x08060000u
#define CAL_SECTOR_NUMBER 7u
#define CAL_SECTOR_BYTES 0x20000u
#else
#define CAL_SECTOR_ADDR 0x080E0000u
#define CAL_SECTOR_NUMBER 11u
#define CAL_SECTOR_BYTES 0x20000u
#endif
/* The record in force: the newest stored one that passes board_cal_bounds, else the build's
 * values (source 0). */
const ppy_cal_record_t *board_cal(void);
uint32_t board_cal_seq(void); /* 0: the build's values */
/* What the boot found, for the debug port: "record 3 (slot 2)", "none stored", ... */
const char *board_cal_state(void);
/* board.h's bounds of each field (CAL_*), the build's own #error figures. */
void board_cal_bounds(ppy_cal_bounds_t *b);
/* Write *r as the newest record and, read back, put it in force (the sensor's zero, the
 * DAC's zero and span, the range): PPY_CALREC_STORED(_ERASED) and *seq, or PPY_CALREC_E_*
 * with the one before still in force. Only while the stage is off: an erase stalls the CPU
 * for up to 4 s with the interrupts masked. */
int board_cal_store(const ppy_cal_record_t *r, uint32_t *seq);
/* The range the calibration in force gives (docs/protocol.md §15.1's derived values): the
 * reach of the DAC's buffered codes, never wider than ±1.6 V or a range the build set. */
void board_range(int32_t *v_min_uv, int32_t *v_max_uv);

/* Why the board last reset (RCC_CSR, power.h), for the debug port. */
const char *board_reset_cause(void);
/* The brown-out level's state at boot: "level 3 (2.7 V)", or why it is not. */
const char *board_bor_state(void);
/* 1 when the clock runs from the HSE as configured, 0 on the HSI fallback. */
int board_on_hse(void);

void board_init(void);
uint32_t board_micros(void);
int board_rx(uint8_t *byte);
int board_tx(const uint8_t *p, size_t n);
void board_debug(const char *text);
void board_dac_write_uv(int32_t uv);
/* The voltage board_dac_write_uv(uv) drives after the board's own clip (dac.h); *clipped 1 if
 * it clipped. Pure: what SAMPLE reports. */
int32_t board_dac_driven_uv(int32_t uv, int *clipped);
void board_output_enable(int on);
void board_led(int on);
/* Start the sample timer (the first sample period_us from now) / stop it. */
void board_timer_start(uint32_t period_us);
void board_timer_stop(void);
void board_watchdog_kick(void);
/* 1 while the sensor cannot be trusted, *detail then says why (the ERROR frame's detail of
 * SENSOR_FAULT): the alarm input low, an ADC overrun or DMA error since the sampling started,
 * an open input. */
#define SENSOR_FAULT_ALARM 1u
#define SENSOR_FAULT_ADC_OVERRUN 2u
#define SENSOR_FAULT_DMA_ERROR 3u
#define SENSOR_FAULT_OPEN_INPUT 4u
#define SENSOR_FAULT_OUTPUT 5u /* the output stage not doing what it is told (sense.h) */
int board_sensor_fault(uint32_t *detail);
/* The output sense since the last call (sense.h): the mean raw readings on the 16-sum scale and
 * their PPY_SENSE_*_OVERRANGE flags; 0 if no sample came since. */
uint32_t board_sense_take(int32_t *v_raw, int32_t *i_raw, uint8_t *flags);
/* The newest sense reading (raw), 1 if it is newer than the one *count names (then updated). */
int board_sense_last(int32_t *v_raw, int32_t *i_raw, uint32_t *count);
/* What the output sense measures (CAL_INFO's features): voltage and current, both builds. */
#define BOARD_SENSE_FEATURES 0x03u
/* The DAC code board_dac_write_uv last wrote (the loop-back build: the code it stands for). */
uint16_t board_dac_code(void);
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
    uint32_t adc_faults;       /* ADC overruns, DMA errors and open inputs (frontend.h) */
} board_stats_t;
/* The counters; the two worst cases start again at zero. */
void board_stats(board_stats_t *out);

/* The oldest reading the sample interrupt latched (latch.h): 1 if one was waiting. */
int board_take_sample(uint32_t *t_us, int32_t *y, int *overrange, uint32_t *missed_before);

#endif
