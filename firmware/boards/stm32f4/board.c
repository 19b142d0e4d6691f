/*
 * The STM32F4 hardware under the protocol core: clocks, pins, USART2 to the host and USART1
 * for debug text (interrupt-driven, ring buffers), TIM2 as the sample clock, ADC1 with DMA
 * (16 conversions per sample, started by the timer event), DAC1 and the power stage's enable,
 * the independent watchdog, and the cycle counter. Register-level, from regs.h.
 *
 * BOARD_LOOPBACK replaces the ADC and the DAC by the fixed-point actuator of fxplant.h, run
 * in the timer interrupt; BOARD_QEMU skips what QEMU's netduinoplus2 does not model (the RCC
 * clock tree) and takes its fixed timer clock.
 */
#include "board.h"

#include "dac.h"
#include "frontend.h"
#include "latch.h"
#include "power.h"
#include "regs.h"
#include "ring.h"
#include "sense.h"
#ifdef BOARD_LOOPBACK
#include "fxplant.h"
#endif

#if defined(BOARD_QEMU) && !defined(BOARD_LOOPBACK)
#error "QEMU=1 needs LOOPBACK=1: QEMU models neither the ADC's conversions nor the DAC"
#endif
#if HSE_HZ % 1000000u != 0 || HSE_HZ < 4000000u || HSE_HZ > 26000000u
#error "HSE_HZ must be a whole number of MHz, 4 ... 26 MHz (the PLL input is 1 MHz)"
#endif
/* USART1 is on APB2, USART2 on APB1; 16x oversampling: BRR = f_PCLK / baud, rounded. */
#define BRR_OF(pclk, baud) (((pclk) + (baud) / 2u) / (baud))
#if BRR_OF(PCLK1_HZ, BAUD) < 16u
#error "BAUD too high for USART2 on a 42 MHz APB1 (at most 2.6 Mbaud)"
#endif
/* The rate the divider really gives must be within 1 % of BAUD (a UART tolerates ~2 %). */
#if (PCLK1_HZ / BRR_OF(PCLK1_HZ, BAUD)) * 100u > BAUD * 101u || \
    (PCLK1_HZ / BRR_OF(PCLK1_HZ, BAUD)) * 100u < BAUD * 99u
#error "BAUD cannot be made within 1 % from 42 MHz"
#endif

#define SYSTICK_RELOAD (HCLK_HZ / 1000u) /* one interrupt a millisecond */
#define CYCLES_PER_US (HCLK_HZ / 1000000u)

static uint8_t rx_mem[512], tx_mem[2048], dbg_mem[2048];
static ppy_ring_t rx_ring, tx_ring, dbg_ring;
static ppy_latch_t latch;
static volatile uint32_t isr_max_cycles, isr_late_max_us, rx_overruns, rx_line_errors;
static volatile uint32_t isr_cycles_total; /* wraps; main.c takes differences */
static int dwt_ok, on_hse;
static uint32_t reset_flags;
static const char *bor_state = "not checked";
/* Sensor faults (SENSOR_FAULT_*, frontend.h): raised by the interrupts, read by the loop,
 * cleared when board_timer_start re-arms the ADC and DMA. */
static volatile ppy_fault_t sensor_fault;
/* What the board drives: the calibrated stage, the buffered codes and the range, from the
 * calibration in force (cal_apply). */
static ppy_dac_t dac_table = {
    DAC_ZERO_CODE, DAC_SPAN_UV, DAC_CODE_MIN, DAC_CODE_MAX, V_MIN_UV, V_MAX_UV,
};
/* The calibration in force and the sensor's zero the sample interrupt subtracts. */
static const ppy_cal_record_t cal_build = CAL_BUILD_RECORD;
static ppy_cal_record_t cal = CAL_BUILD_RECORD;
static uint32_t cal_seq;
static volatile int32_t y_zero_sum = Y_ZERO_SUM;
static char cal_state[96] = "not loaded";
/* The output sense's readings since the loop last took them (sample interrupt -> loop). */
static ppy_sense_acc_t sense_acc;
static volatile int32_t sense_last_v, sense_last_i; /* the newest reading, for the check */
static volatile uint32_t sense_count;               /* readings since boot (wraps) */
static volatile uint16_t dac_code_now = DAC_ZERO_CODE;
static volatile int stage_enabled;

#ifdef BOARD_LOOPBACK
#define LOOP_P1_PER_S 0.558
#define LOOP_P2_PER_S 21.5
#define LOOP_G1_MM_PER_V 1.0
#define LOOP_G2_MM_PER_V 0.18
/* The simulated trilayer: the second-order model (24) of the simulated actuator of ppybench
 * (`ppybench model`), poles 0.558/s and 21.5/s, DC gain 1.18 mm/V; a ±10 mm sensor. */
static ppy_fxplant_t plant;
static volatile int32_t plant_v_uv; /* what the "DAC" holds */
static const ppy_fxplant_params_t plant_params = {
    {PPY_FX_GAIN_Q20(LOOP_G1_MM_PER_V), PPY_FX_GAIN_Q20(LOOP_G2_MM_PER_V)},
    {PPY_FX_K_Q32(LOOP_P1_PER_S), PPY_FX_K_Q32(LOOP_P2_PER_S)},
    10000000,
};
/* The actuator's electrical side for the sense channels: 15 Ω in series with the double
 * layer, through the 1 Ω isolation resistor; a time constant of 16 Ω x 0.1 F driven, 15 Ω x
 * 0.1 F through the closed shunt (docs/firmware.md, "Output sense"). */
#define LOOP_ACT_R_MOHM 15000
#define LOOP_R7_MOHM 1000
#define LOOP_TAU_ON_US 1600000
#define LOOP_TAU_SHUNT_US 1500000
static int64_t loop_vc_uv; /* the double layer's voltage */
#else
static volatile uint16_t adc_buf[ADC_OVERSAMPLE];
/* ADC2's burst at the same timer event: 8 voltage and 8 current conversions, alternating. */
static volatile uint16_t sense_buf[16];
#endif

/* ------------------------------------------------------------------ pins */

static void gpio_mode(uint32_t base, uint32_t pin, uint32_t mode)
{
    GPIO_MODER(base) = (GPIO_MODER(base) & ~(3u << (2u * pin))) | (mode << (2u * pin));
}

static void gpio_af(uint32_t base, uint32_t pin, uint32_t af)
{
    uint32_t n = pin / 8u, shift = 4u * (pin % 8u);
    GPIO_AFR(base, n) = (GPIO_AFR(base, n) & ~(15u << shift)) | (af << shift);
    gpio_mode(base, pin, GPIO_MODE_AF);
}

static void gpio_write(uint32_t base, uint32_t pin, int on)
{
    GPIO_BSRR(base) = on ? (1u << pin) : (1u << (pin + 16u));
}

/* ------------------------------------------------------------------ clocks */

static int wait_bits(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t tries)
{
    while (tries-- > 0u) {
        if ((*reg & mask) == want) {
            return 1;
        }
        IWDG_KR = IWDG_KEY_KICK;
    }
    return 0;
}

static void fail_safe_reset(void);

#ifndef BOARD_QEMU
/* HSE (or, if it does not start within ~20 ms, HSI) -> PLL at 1 MHz in, 336 MHz VCO,
 * /2 = 168 MHz SYSCLK, /7 = 48 MHz; 5 flash wait states for 168 MHz at 2.7-3.6 V. */
static void clock_init(void)
{
    uint32_t pllm, src;
    FLASH_ACR = 5u | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CR |= HSE_BYPASS ? RCC_CR_HSEBYP : 0u;
    RCC_CR |= RCC_CR_HSEON;
    on_hse = wait_bits(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, 200000u);
    if (on_hse) {
        pllm = HSE_HZ / 1000000u;
        src = RCC_PLLCFGR_PLLSRC_HSE;
    } else {
        RCC_CR &= ~(RCC_CR_HSEON | RCC_CR_HSEBYP);
        pllm = 16u;
        src = 0u;
    }
    /* Only the fields set here change (the F446's PLLR keeps its reset value). */
    RCC_PLLCFGR = (RCC_PLLCFGR & ~(0x3Fu | (0x1FFu << 6) | (3u << 16) | (1u << 22) | (15u << 24))) |
                  pllm | (336u << 6) | src | (7u << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_bits(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, 200000u)) {
        fail_safe_reset(); /* a PLL that does not lock: no timing can be trusted */
    }
    RCC_CFGR = (RCC_CFGR & ~((15u << 4) | (7u << 10) | (7u << 13) | 3u)) | RCC_CFGR_PPRE1_DIV4 |
               RCC_CFGR_PPRE2_DIV2 | RCC_CFGR_SW_PLL;
    if (!wait_bits(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, 200000u)) {
        fail_safe_reset();
    }
}
#endif

int board_on_hse(void)
{
    return on_hse;
}

const char *board_reset_cause(void)
{
    return ppy_reset_cause(reset_flags);
}

const char *board_bor_state(void)
{
    return bor_state;
}

#ifndef BOARD_QEMU
/* The brown-out reset at level 3 (2.70 V falling): below it the chip is held in reset, where
 * 168 MHz with 5 wait states needs 2.7 V and the factory setting (BOR off) resets only at the
 * PDR, about 1.7 V. Checked at every boot and programmed once (FLASH_OPTCR, RM0090 §3.7),
 * then a reset so that the level in force is the one read back. */
static void bor_init(void)
{
    uint32_t want;
    if (ppy_bor_is_level3(FLASH_OPTCR, &want)) {
        bor_state = "level 3 (2.70 V)";
        return;
    }
    FLASH_OPTKEYR = FLASH_OPTKEY1;
    FLASH_OPTKEYR = FLASH_OPTKEY2;
    if (!wait_bits(&FLASH_SR, FLASH_SR_BSY, 0u, 1000000u)) {
        bor_state = "NOT programmed (flash busy): BOR off";
        FLASH_OPTCR |= FLASH_OPTCR_OPTLOCK;
        return;
    }
    FLASH_OPTCR = want;
    FLASH_OPTCR = want | FLASH_OPTCR_OPTSTRT;
    /* The option bytes' erase and write take up to ~30 ms: wait_bits kicks the IWDG. */
    if (!wait_bits(&FLASH_SR, FLASH_SR_BSY, 0u, 5000000u) ||
        !ppy_bor_is_level3(FLASH_OPTCR, &want)) {
        bor_state = "NOT programmed (the option bytes did not take it): BOR off";
        FLASH_OPTCR |= FLASH_OPTCR_OPTLOCK;
        return;
    }
    FLASH_OPTCR |= FLASH_OPTCR_OPTLOCK;
    SCB_AIRCR = SCB_AIRCR_RESET; /* the stage is still off: nothing has enabled it */
    for (;;) {
    }
}
#endif

/* ------------------------------------------------------------------ time, cycles */

#ifdef BOARD_QEMU
/* QEMU 7.2's TIM2-5 schedule each update event at the current virtual time plus the event's
 * absolute time (a bug of that version's alarm arithmetic): the first comes after seconds and
 * the gaps double. The QEMU build therefore takes its sample interrupt from SysTick, which QEMU
 * models exactly, reprogrammed to the sample period while streaming. */
#define SAMPLE_FROM_SYSTICK 1
static void sample_isr(void);
static volatile int systick_sampling;
#endif

/* board_micros() is the µs at SysTick's last wrap plus the part of the current period that
 * has elapsed; the period is 1 ms, or the sample period while a SysTick-driven stream runs. */
static volatile uint32_t systick_base_us;
static volatile uint32_t systick_period_us = 1000u;
static volatile uint32_t systick_reload = SYSTICK_RELOAD;

void SysTick_Handler(void)
{
    systick_base_us += systick_period_us;
#ifdef SAMPLE_FROM_SYSTICK
    if (systick_sampling) {
        sample_isr();
    }
#endif
}

/* The SysTick base and the elapsed part of its period, consistently: a wrap whose interrupt
 * has not run yet (pending, e.g. while a higher-priority handler runs) counts as well. */
static void systick_now(uint32_t *base_out, uint32_t *elapsed_out)
{
    uint32_t base, v1, v2, pending;
    do {
        base = systick_base_us;
        v1 = SYST_CVR;
        pending = SCB_ICSR & SCB_ICSR_PENDSTSET;
        v2 = SYST_CVR;
    } while (base != systick_base_us);
    if (pending) {
        /* The wrap came before the pending bit was read, so v2 is after it. */
        *base_out = base + systick_period_us;
        *elapsed_out = systick_reload - 1u - v2;
    } else {
        *base_out = base;
        *elapsed_out = systick_reload - 1u - v1;
    }
}

uint32_t board_micros(void)
{
    uint32_t base, elapsed;
    systick_now(&base, &elapsed);
    return base + elapsed / CYCLES_PER_US;
}

/* SysTick with a new period, continuing the µs clock from now. */
static void systick_program(uint32_t period_us)
{
    uint32_t now = board_micros();
    SYST_CSR = 0;
    systick_base_us = now;
    systick_period_us = period_us;
    systick_reload = period_us * CYCLES_PER_US;
    SYST_RVR = systick_reload - 1u;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE_CPU;
}

uint32_t board_cycles(void)
{
    uint32_t base, elapsed;
    if (dwt_ok) {
        return DWT_CYCCNT;
    }
    systick_now(&base, &elapsed);
    /* Wraps every 25 s: only differences over short spans are used. */
    return base * CYCLES_PER_US + elapsed;
}

int board_cycles_from_dwt(void)
{
    return dwt_ok;
}

/* Two reads of the cycle counter around a loop of exactly 2n instructions (subs, bne), with
 * interrupts masked: the difference of two n says what one instruction counts, the rest is
 * what a measurement itself costs. */
uint32_t board_cycles_of_loop(uint32_t n)
{
    uint32_t c0, c1;
    __asm__ __volatile__("cpsid i" ::: "memory");
    c0 = board_cycles();
    __asm__ __volatile__("1: subs %0, %0, #1\n\t"
                         "bne 1b"
                         : "+r"(n)
                         :
                         : "cc");
    c1 = board_cycles();
    __asm__ __volatile__("cpsie i" ::: "memory");
    return c1 - c0;
}

static void cycles_init(void)
{
    uint32_t a, i;
    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    a = DWT_CYCCNT;
    for (i = 0; i < 100u; i++) {
        __asm__ __volatile__("nop");
    }
    /* QEMU reads the DWT as zero: fall back to SysTick, which counts core clocks too. */
    dwt_ok = DWT_CYCCNT != a;
}

/* ------------------------------------------------------------------ serial */

static void usart_init(uint32_t base, uint32_t brr, uint32_t cr1)
{
    USART_CR1(base) = 0;
    USART_BRR(base) = brr;
    USART_CR3(base) = 0;
    /* Clears TC and RXNE (TXE is read-only on the chip). QEMU up to 7.2 resets SR with TXE
     * clear, and a write of SR is what sets it there: without this no TX interrupt comes. */
    USART_SR(base) = 0;
    USART_CR1(base) = USART_CR1_UE | cr1;
}

static void nvic_enable(uint32_t irq, uint8_t priority)
{
    NVIC_IPR(irq) = (uint8_t)(priority << 4); /* the F4 implements the top 4 bits */
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

void USART2_IRQHandler(void)
{
    uint32_t sr = USART_SR(USART2_BASE);
    uint8_t byte;
    if (sr & (USART_SR_RXNE | USART_SR_ORE | USART_SR_FE | USART_SR_NE | USART_SR_PE)) {
        /* Reading DR after SR clears RXNE and the error flags. */
        byte = (uint8_t)USART_DR(USART2_BASE);
        if (sr & USART_SR_ORE) {
            rx_overruns++;
        }
        if (sr & (USART_SR_FE | USART_SR_NE | USART_SR_PE)) {
            rx_line_errors++;
        }
        if (sr & USART_SR_RXNE) {
            if (!ppy_ring_put(&rx_ring, byte)) {
                rx_overruns++;
            }
        }
    }
#ifndef BOARD_QEMU
    /* (The QEMU build never sets TXEIE: its loop writes DR, start_tx below. Its interrupt is
     * the received byte's alone, and a CR1 read less a byte counts there.) */
    if ((USART_CR1(USART2_BASE) & USART_CR1_TXEIE) && (sr & USART_SR_TXE)) {
        if (ppy_ring_get(&tx_ring, &byte)) {
            USART_DR(USART2_BASE) = byte;
        } else {
            USART_CR1(USART2_BASE) &= ~USART_CR1_TXEIE;
        }
    }
#endif
}

void USART1_IRQHandler(void)
{
    uint8_t byte;
    if (USART_SR(USART1_BASE) & USART_SR_TXE) {
        if (ppy_ring_get(&dbg_ring, &byte)) {
            USART_DR(USART1_BASE) = byte;
        } else {
            USART_CR1(USART1_BASE) &= ~USART_CR1_TXEIE;
        }
    }
}

int board_rx(uint8_t *byte)
{
    return ppy_ring_get(&rx_ring, byte);
}

#ifdef BOARD_QEMU
/* QEMU 7.2 (Debian 12) raises no USART transmit interrupt, and a DR write there completes at
 * once: the loop, the rings' only consumer in this build, empties them itself. TXE is read
 * once: QEMU's DR write leaves it set, and every read of SR also wakes QEMU's main loop to look
 * for host input (qemu_chr_fe_accept_input), which with one read a byte was 29 wake-ups for
 * nothing per SAMPLE frame, each taking the lock the next host byte needs. */
static void start_tx(uint32_t base, ppy_ring_t *r)
{
    uint8_t byte;
    if (USART_SR(base) & USART_SR_TXE) {
        while (ppy_ring_get(r, &byte)) {
            USART_DR(base) = byte;
        }
    }
}
#else
/* The ISR clears TXEIE when its ring runs dry; setting it again is what restarts an idle
 * transmitter. The loop's read-modify-write of CR1 must not interleave with the ISR's. */
static void start_tx(uint32_t base, ppy_ring_t *r)
{
    (void)r;
    __asm__ __volatile__("cpsid i" ::: "memory");
    USART_CR1(base) |= USART_CR1_TXEIE;
    __asm__ __volatile__("cpsie i" ::: "memory");
}
#endif

int board_tx(const uint8_t *p, size_t n)
{
    int ok = ppy_ring_put_all(&tx_ring, p, n);
    if (ok) {
        start_tx(USART2_BASE, &tx_ring);
    }
    return ok;
}

void board_debug(const char *text)
{
    size_t n = 0;
    while (text[n] != '\0') {
        n++;
    }
    if (ppy_ring_put_all(&dbg_ring, (const uint8_t *)text, n)) {
        start_tx(USART1_BASE, &dbg_ring);
    }
}

/* ------------------------------------------------------------------ output stage */

void board_output_enable(int on)
{
    stage_enabled = on;
    gpio_write(GPIOA_BASE, PIN_ENABLE, on);
}

uint16_t board_dac_code(void)
{
    return dac_code_now;
}

static void sense_put(int32_t v_raw, int32_t i_raw, uint8_t flags)
{
    ppy_sense_add(&sense_acc, v_raw, i_raw, flags);
    sense_last_v = v_raw;
    sense_last_i = i_raw;
    sense_count++;
}

int board_sense_last(int32_t *v_raw, int32_t *i_raw, uint32_t *count)
{
    uint32_t c;
    do {
        c = sense_count;
        *v_raw = sense_last_v;
        *i_raw = sense_last_i;
    } while (c != sense_count);
    if (c == *count) {
        return 0;
    }
    *count = c;
    return 1;
}

uint32_t board_sense_take(int32_t *v_raw, int32_t *i_raw, uint8_t *flags)
{
    uint32_t n;
    __asm__ __volatile__("cpsid i" ::: "memory");
    n = ppy_sense_take(&sense_acc, v_raw, i_raw, flags);
    __asm__ __volatile__("cpsie i" ::: "memory");
    return n;
}

void board_led(int on)
{
    gpio_write(GPIOA_BASE, PIN_LED, on);
}

int32_t board_dac_driven_uv(int32_t uv, int *clipped)
{
    return ppy_dac_clip(&dac_table, uv, clipped);
}

void board_dac_write_uv(int32_t uv)
{
    /* code = zero + uv * 4096 / span, rounded, in 64 bits, within the board's range. */
    uint32_t code = ppy_dac_code(&dac_table, uv, NULL, NULL);
    dac_code_now = (uint16_t)code;
#ifdef BOARD_LOOPBACK
    plant_v_uv = board_dac_driven_uv(uv, NULL); /* the model sees what a board would drive */
#else
    DAC_DHR12R1 = code;
#endif
}

int board_sensor_fault(uint32_t *detail)
{
    uint32_t f = sensor_fault.first;
#ifndef BOARD_LOOPBACK
    /* Low: the sensor's alarm, or nothing driving the input (the pull-down). */
    if ((GPIO_IDR(GPIOB_BASE) & (1u << PIN_ALARM)) == 0u) {
        f = SENSOR_FAULT_ALARM;
    }
#endif
    *detail = f;
    return f != 0u;
}



/* ------------------------------------------------------------------ calibration */

void board_cal_bounds(ppy_cal_bounds_t *b)
{
    static const ppy_cal_bounds_t bounds = {
        {CAL_Y_ZERO_SUM_MIN, CAL_Y_PM_PER_COUNT_MIN, CAL_DAC_ZERO_CODE_MIN, CAL_DAC_SPAN_UV_MIN,
         CAL_VSENSE_ZERO_MIN, CAL_VSENSE_NV_PER_COUNT_MIN, CAL_ISENSE_ZERO_MIN,
         CAL_ISENSE_NA_PER_COUNT_MIN},
        {CAL_Y_ZERO_SUM_MAX, CAL_Y_PM_PER_COUNT_MAX, CAL_DAC_ZERO_CODE_MAX, CAL_DAC_SPAN_UV_MAX,
         CAL_VSENSE_ZERO_MAX, CAL_VSENSE_NV_PER_COUNT_MAX, CAL_ISENSE_ZERO_MAX,
         CAL_ISENSE_NA_PER_COUNT_MAX},
    };
    *b = bounds;
}

const ppy_cal_record_t *board_cal(void)
{
    return &cal;
}

uint32_t board_cal_seq(void)
{
    return cal_seq;
}

const char *board_cal_state(void)
{
    return cal_state;
}

/* The range of docs/protocol.md §15.1, in board.h's own macros (the reach's DAC_CODE_MIN/MAX,
 * STAGE_SAFE_UV, a build's V_MIN_UV/V_MAX_UV): what board.h computes at build time, again
 * for the values in force. */
static void range_of(const ppy_cal_record_t *r, int32_t *lo, int32_t *hi)
{
#if V_RANGE_SET
    const int64_t set_lo = V_MIN_UV, set_hi = V_MAX_UV;
#else
    const int64_t set_lo = INT32_MIN, set_hi = INT32_MAX;
#endif
    ppy_dac_range(r->dac_zero_code, (int32_t)r->dac_span_uv, DAC_CODE_MIN, DAC_CODE_MAX,
                  STAGE_SAFE_UV, set_lo, set_hi, lo, hi);
}

void board_range(int32_t *v_min_uv, int32_t *v_max_uv)
{
    *v_min_uv = dac_table.v_min_uv;
    *v_max_uv = dac_table.v_max_uv;
}

static void cal_apply(const ppy_cal_record_t *r)
{
    cal = *r;
    dac_table.zero_code = r->dac_zero_code;
    dac_table.span_uv = (int32_t)r->dac_span_uv;
    range_of(r, &dac_table.v_min_uv, &dac_table.v_max_uv);
    y_zero_sum = r->y_zero;
}

static char *put_text(char *p, const char *end, const char *s)
{
    while (*s != '\0' && p < end) {
        *p++ = *s++;
    }
    return p;
}

static char *put_num(char *p, const char *end, uint32_t v)
{
    char tmp[10];
    int n = 0;
    do {
        tmp[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u);
    while (n > 0 && p < end) {
        *p++ = tmp[--n];
    }
    return p;
}

#ifdef BOARD_QEMU
/* RAM standing in for the sector (QEMU writes nothing to its flash): erase and program as a
 * NOR flash does them, programming only clearing bits. */
static uint8_t cal_sector[CAL_SECTOR_BYTES] __attribute__((section(".noinit"), aligned(4)));

static int sector_erase(void *ctx)
{
    uint32_t i;
    (void)ctx;
    for (i = 0; i < CAL_SECTOR_BYTES; i++) {
        cal_sector[i] = 0xFFu;
    }
    return 1;
}

static int sector_program(void *ctx, uint32_t off, const uint8_t *p, uint32_t n)
{
    uint32_t i;
    (void)ctx;
    if (off > CAL_SECTOR_BYTES || n > CAL_SECTOR_BYTES - off) {
        return 0;
    }
    for (i = 0; i < n; i++) {
        cal_sector[off + i] &= p[i];
    }
    return 1;
}
#define CAL_SECTOR ((const uint8_t *)cal_sector)
#else
#define CAL_SECTOR ((const uint8_t *)(uintptr_t)CAL_SECTOR_ADDR)
/* The F4's flash interface (RM0090 / RM0390 §3.6): while an erase or a write runs, a read of
 * the flash stalls the bus, so the code that waits runs from RAM (.ramfunc, copied with
 * .data) with the interrupts masked (a vector fetch would stall for the erase's seconds) and
 * kicks the IWDG itself. Bounded: a flash that never ends an operation is a failure. */
#define RAMFUNC __attribute__((section(".ramfunc"), noinline, long_call))

RAMFUNC static int flash_wait(uint32_t tries)
{
    while ((FLASH_SR & FLASH_SR_BSY) != 0u) {
        IWDG_KR = IWDG_KEY_KICK;
        if (tries-- == 0u) {
            return 0;
        }
    }
    return (FLASH_SR & FLASH_SR_ERRORS) == 0u;
}

RAMFUNC static int flash_erase_sector(void)
{
    FLASH_CR = FLASH_CR_SER | FLASH_CR_SNB(CAL_SECTOR_NUMBER) | FLASH_CR_PSIZE_X32;
    FLASH_CR |= FLASH_CR_STRT;
    /* A 128 KiB sector takes 1-2 s, 4 s at most (x32); ~8 cycles a try at 168 MHz. */
    return flash_wait(200000000u);
}

RAMFUNC static int flash_program_words(volatile uint32_t *dst, const uint32_t *src, uint32_t n)
{
    uint32_t i;
    FLASH_CR = FLASH_CR_PG | FLASH_CR_PSIZE_X32;
    for (i = 0; i < n; i++) {
        dst[i] = src[i];
        if (!flash_wait(100000u)) { /* 16 µs a word typically, 100 µs at most */
            return 0;
        }
    }
    return 1;
}

/* Unlock, clear old error flags, run op, lock; the data cache off meanwhile and reset after,
 * so that no read returns what the sector held before. */
static int flash_op(int erase, uint32_t off, const uint8_t *p, uint32_t n)
{
    uint32_t words[PPY_CALREC_BYTES / 4u];
    uint32_t i;
    int ok;
    if (!erase) {
        if (off % 4u != 0u || n % 4u != 0u || n > sizeof words || off > CAL_SECTOR_BYTES ||
            n > CAL_SECTOR_BYTES - off) {
            return 0;
        }
        for (i = 0; i < n; i++) {
            ((uint8_t *)words)[i] = p[i];
        }
    }
    __asm__ __volatile__("cpsid i" ::: "memory");
    if (!wait_bits(&FLASH_SR, FLASH_SR_BSY, 0u, 1000000u)) {
        __asm__ __volatile__("cpsie i" ::: "memory");
        return 0;
    }
    FLASH_KEYR = FLASH_KEY1;
    FLASH_KEYR = FLASH_KEY2;
    FLASH_SR = FLASH_SR_ERRORS; /* write 1 to clear */
    FLASH_ACR &= ~FLASH_ACR_DCEN;
    ok = erase ? flash_erase_sector()
               : flash_program_words((volatile uint32_t *)(uintptr_t)(CAL_SECTOR_ADDR + off),
                                     words, n / 4u);
    FLASH_CR = FLASH_CR_LOCK;
    FLASH_ACR |= FLASH_ACR_DCRST;
    FLASH_ACR &= ~FLASH_ACR_DCRST;
    FLASH_ACR |= FLASH_ACR_DCEN;
    __asm__ __volatile__("cpsie i" ::: "memory");
    return ok;
}

static int sector_erase(void *ctx)
{
    (void)ctx;
    return flash_op(1, 0, NULL, 0);
}

static int sector_program(void *ctx, uint32_t off, const uint8_t *p, uint32_t n)
{
    (void)ctx;
    return flash_op(0, off, p, n);
}
#endif

static const ppy_cal_flash_t cal_flash = {
    CAL_SECTOR, CAL_SECTOR_BYTES, NULL, sector_program, sector_erase,
};

/* The debug port's account of what is in force: bad is ppy_calrec_load's verdict. */
static void cal_describe(const ppy_cal_scan_t *sc, uint32_t bad)
{
    char *p = cal_state, *end = cal_state + sizeof cal_state - 1u;
    if (bad == PPY_CALREC_FROM_RECORD) {
        p = put_text(p, end, "record ");
        p = put_num(p, end, sc->seq);
        p = put_text(p, end, " (slot ");
        p = put_num(p, end, sc->slot);
        p = put_text(p, end, ")");
    } else if (bad == PPY_CALREC_NO_RECORD) {
        p = put_text(p, end, "none stored, the build's values");
    } else {
        p = put_text(p, end, "record ");
        p = put_num(p, end, sc->seq);
        p = put_text(p, end, " IGNORED (the field at offset ");
        p = put_num(p, end, bad);
        p = put_text(p, end, " out of its bounds), the build's values");
    }
    if (sc->damaged != 0u) {
        p = put_text(p, end, "; ");
        p = put_num(p, end, sc->damaged);
        p = put_text(p, end, " unreadable slot(s)");
    }
    *p = '\0';
}

/* At boot: the newest record, checked against board.h's bounds, or the build's values. */
static void cal_init(void)
{
    ppy_cal_scan_t sc;
    ppy_cal_bounds_t b;
    ppy_cal_record_t r;
    uint32_t bad;
    board_cal_bounds(&b);
    ppy_calrec_scan(cal_flash.sector, cal_flash.sector_bytes, &sc);
#ifdef BOARD_QEMU
    /* RAM after a power-on holds no erased sector: erase it, as a new chip's flash is. */
    if (sc.valid == 0u && sc.next_free == sc.slots) {
        (void)sector_erase(NULL);
        ppy_calrec_scan(cal_flash.sector, cal_flash.sector_bytes, &sc);
    }
#endif
    bad = ppy_calrec_load(&sc, &b, &cal_build, &r);
    cal_apply(&r);
    cal_seq = bad == PPY_CALREC_FROM_RECORD ? sc.seq : 0u;
    cal_describe(&sc, bad);
}

int board_cal_store(const ppy_cal_record_t *r, uint32_t *seq)
{
    ppy_cal_bounds_t b;
    int rc;
    board_cal_bounds(&b);
    rc = ppy_calrec_store(&cal_flash, r, &b, seq);
    if (rc >= 0) {
        ppy_cal_scan_t sc;
        cal_apply(r);
        cal_seq = *seq;
        ppy_calrec_scan(cal_flash.sector, cal_flash.sector_bytes, &sc);
        cal_describe(&sc, PPY_CALREC_FROM_RECORD);
    }
    return rc;
}

/* ------------------------------------------------------------------ sampling */

static void sample_isr_done(uint32_t c0, uint32_t late_us)
{
    uint32_t c = board_cycles() - c0;
    isr_cycles_total += c;
    if (c > isr_max_cycles) {
        isr_max_cycles = c;
    }
    if (late_us > isr_late_max_us) {
        isr_late_max_us = late_us;
    }
}

#ifdef BOARD_LOOPBACK
/* A raw sense reading of x (µV or µA) through the default scale (a board calibrated to the
 * build's values reads x back), clipped to the 16-sum's range; *flag if near a rail. */
static int32_t loop_raw(int64_t x, int32_t zero, uint32_t n_per_count, uint8_t bit, uint8_t *flags)
{
    int64_t raw = zero + x * 1000 / (int64_t)n_per_count;
    raw = raw < 0 ? 0 : raw > 65520 ? 65520 : raw;
    if (raw < 16 * SENSE_RAIL_MARGIN || raw > 65520 - 16 * SENSE_RAIL_MARGIN) {
        *flags |= bit;
    }
    return (int32_t)raw;
}

/* The sense channels of the loop-back build over the period that ends now: the stage drives
 * the DAC's voltage into R7, the actuator's 15 Ω and its double layer while enabled; else the
 * shunt holds the terminal at 0 V and the stage gives no current. */
static void loop_sense(uint32_t period_us)
{
    int64_t v_out = stage_enabled ? plant_v_uv : 0, i_ua = 0, v_act = 0;
    uint8_t flags = 0;
    int32_t v_raw, i_raw;
    if (stage_enabled) {
        i_ua = (v_out - loop_vc_uv) * 1000 / (LOOP_ACT_R_MOHM + LOOP_R7_MOHM);
        v_act = v_out - i_ua * LOOP_R7_MOHM / 1000;
        loop_vc_uv += (v_out - loop_vc_uv) * (int64_t)period_us / LOOP_TAU_ON_US;
    } else {
        loop_vc_uv -= loop_vc_uv * (int64_t)period_us / LOOP_TAU_SHUNT_US;
    }
    v_raw = loop_raw(v_act, VSENSE_ZERO_DEFAULT, VSENSE_NV_PER_COUNT_DEFAULT,
                     PPY_SENSE_V_OVERRANGE, &flags);
    i_raw = loop_raw(i_ua, ISENSE_ZERO_DEFAULT, ISENSE_NA_PER_COUNT_DEFAULT,
                     PPY_SENSE_I_OVERRANGE, &flags);
    sense_put(v_raw, i_raw, flags);
}

/* The sample interrupt of the loop-back build: the actuator over the period that ends now
 * under the voltage held, then its reading. */
static void sample_isr(void)
{
    uint32_t c0 = board_cycles(), now = board_micros();
    int over;
    int32_t y;
    ppy_fxplant_advance(&plant, plant_v_uv, latch.period_us);
    /* The model's sensor at the build's scale, around the build's zero: a stored zero then
     * shifts y as it would a board's raw sum. */
    y = ppy_fxplant_counts(&plant, Y_PM_PER_COUNT, &over) + (Y_ZERO_SUM - y_zero_sum);
    loop_sense(latch.period_us);
    sample_isr_done(c0, ppy_latch_isr(&latch, y, over, now));
}

void TIM2_IRQHandler(void)
{
    if (TIM2_SR & TIM_SR_UIF) {
        TIM2_SR = ~TIM_SR_UIF;
        sample_isr();
    }
}
#else
static const ppy_frontend_t frontend = {FE_CODE_LO, FE_CODE_HI, FE_OPEN_BELOW_SUM};

/* The sample interrupt: the 16 conversions the timer event started are in adc_buf. A DMA
 * error (transfer or direct-mode) stops the stream: its buffer cannot be trusted. */
void DMA2_Stream0_IRQHandler(void)
{
    uint32_t c0 = board_cycles(), now, sum;
    uint32_t isr = DMA2_LISR;
    int over;
    DMA2_LIFCR = DMA_LIFCR_ALL0 | DMA_LIFCR_ALL2;
    if (isr & (DMA_LISR_TEIF0 | DMA_LISR_DMEIF0)) {
        DMA2_S0CR &= ~DMA_SCR_EN; /* the hardware has already disabled it on TEIF */
        ppy_fault_raise(&sensor_fault, SENSOR_FAULT_DMA_ERROR);
        return;
    }
    if (!(isr & DMA_LISR_TCIF0) || sensor_fault.first != 0u) {
        return; /* after a fault no reading is latched until the next arm */
    }
    if (isr & (DMA_LISR_TEIF2 | DMA_LISR_DMEIF2)) {
        DMA2_S2CR &= ~DMA_SCR_EN; /* the sense's stream: its buffer cannot be trusted either */
        ppy_fault_raise(&sensor_fault, SENSOR_FAULT_DMA_ERROR);
        return;
    }
    now = board_micros();
    if (ppy_frontend_read(&frontend, adc_buf, ADC_OVERSAMPLE, &sum, &over) == PPY_FE_OPEN) {
        ppy_fault_raise(&sensor_fault, SENSOR_FAULT_OPEN_INPUT);
    }
    {
        /* ADC2's shorter burst (30 µs against 52) is complete by now. */
        int v_rail, i_rail;
        int32_t v = ppy_sense_sum16(sense_buf, 8u, 2u, SENSE_RAIL_MARGIN, &v_rail);
        int32_t i = ppy_sense_sum16(sense_buf + 1, 8u, 2u, SENSE_RAIL_MARGIN, &i_rail);
        sense_put(v, i, (uint8_t)((v_rail ? PPY_SENSE_V_OVERRANGE : 0u) |
                                  (i_rail ? PPY_SENSE_I_OVERRANGE : 0u)));
    }
    sample_isr_done(c0, ppy_latch_isr(&latch, (int32_t)sum - y_zero_sum, over, now));
}

/* An ADC overrun: a conversion was lost, so the DMA buffer is out of step with the sequence,
 * and the ADC stops its DMA requests (RM0090 §13.8.1). The stream stops with SENSOR_FAULT;
 * the next START re-arms both (adc_dma_arm). */
void ADC_IRQHandler(void)
{
    if (ADC1_SR & ADC_SR_OVR) {
        ADC1_CR2 &= ~(ADC_CR2_DMA | ADC_CR2_EXTEN_RISING);
        ADC1_SR = ~ADC_SR_OVR;
        ppy_fault_raise(&sensor_fault, SENSOR_FAULT_ADC_OVERRUN);
    }
    if (ADC2_SR & ADC_SR_OVR) { /* the sense's ADC: the same recovery */
        ADC2_CR2 &= ~(ADC_CR2_DMA | ADC_CR2_EXTEN_RISING);
        ADC2_SR = ~ADC_SR_OVR;
        ppy_fault_raise(&sensor_fault, SENSOR_FAULT_ADC_OVERRUN);
    }
}

static void adc_init(void)
{
    gpio_mode(GPIOA_BASE, 0u, GPIO_MODE_ANALOG);
    ADC_CCR = ADC_CCR_ADCPRE_DIV4;          /* 84 / 4 = 21 MHz (at most 36) */
    ADC1_SMPR2 = 3u;                        /* channel 0: 56 cycles, 3.2 µs a conversion */
    ADC1_SQR1 = (ADC_OVERSAMPLE - 1u) << 20; /* 16 conversions, every rank channel 0 */
    ADC1_SQR2 = 0;
    ADC1_SQR3 = 0;
    ADC1_CR1 = ADC_CR1_SCAN | ADC_CR1_OVRIE;
    ADC1_CR2 = ADC_CR2_ADON;
    /* The output sense on ADC2 (board.h): PA1 (IN1) and PB0 (IN8), both ADC2's channels too,
     * 28-cycle sampling (U5's followers drive them, docs/rig/), 16 conversions alternating
     * 1, 8, 1, 8, ...: 16 x (28 + 12) clocks at 21 MHz = 30 µs, done before ADC1's 52 µs. */
#if SENSE_V_ADC_CHANNEL != 1u || SENSE_I_ADC_CHANNEL != 8u
#error "ADC2's sequence below is written for the sense on channels 1 and 8"
#endif
    gpio_mode(GPIOA_BASE, SENSE_V_GPIO_PIN, GPIO_MODE_ANALOG);
    gpio_mode(GPIOB_BASE, SENSE_I_GPIO_PIN, GPIO_MODE_ANALOG);
    ADC2_SMPR2 = (2u << 3) | (2u << 24); /* channel 1 and channel 8: 28 cycles */
    /* Ranks 1-6 in SQR3, 7-12 in SQR2, 13-16 and the length in SQR1; odd ranks channel 1. */
    ADC2_SQR3 = (1u << 0) | (8u << 5) | (1u << 10) | (8u << 15) | (1u << 20) | (8u << 25);
    ADC2_SQR2 = (1u << 0) | (8u << 5) | (1u << 10) | (8u << 15) | (1u << 20) | (8u << 25);
    ADC2_SQR1 = (16u - 1u) << 20 | (1u << 0) | (8u << 5) | (1u << 10) | (8u << 15);
    ADC2_CR1 = ADC_CR1_SCAN | ADC_CR1_OVRIE;
    ADC2_CR2 = ADC_CR2_ADON;
}

/* Re-arm the DMA at the first element so that a stop in mid-sequence cannot misalign the
 * next start. */
static void adc_dma_arm(void)
{
    DMA2_S0CR &= ~DMA_SCR_EN;
    (void)wait_bits(&DMA2_S0CR, DMA_SCR_EN, 0u, 10000u);
    DMA2_LIFCR = DMA_LIFCR_ALL0;
    ADC1_CR2 &= ~(ADC_CR2_DMA | ADC_CR2_DDS | ADC_CR2_EXTEN_RISING);
    ADC1_SR = 0;
    DMA2_S0PAR = ADC1_DR_ADDR;
    DMA2_S0M0AR = (uint32_t)(uintptr_t)adc_buf;
    DMA2_S0NDTR = ADC_OVERSAMPLE;
    DMA2_S0CR = DMA_SCR_CIRC | DMA_SCR_MINC | DMA_SCR_PSIZE_16 | DMA_SCR_MSIZE_16 |
                DMA_SCR_PL_HIGH | DMA_SCR_TCIE | DMA_SCR_TEIE |
                DMA_SCR_DMEIE; /* channel 0, peripheral to memory */
    DMA2_S0CR |= DMA_SCR_EN;
    ADC1_CR2 |= ADC_CR2_DMA | ADC_CR2_DDS | ADC_CR2_EXTSEL_TIM2_TRGO | ADC_CR2_EXTEN_RISING;
    /* ADC2 and its stream likewise, on the same trigger; its errors are read in stream 0's
     * interrupt (no interrupt of its own). */
    DMA2_S2CR &= ~DMA_SCR_EN;
    (void)wait_bits(&DMA2_S2CR, DMA_SCR_EN, 0u, 10000u);
    DMA2_LIFCR = DMA_LIFCR_ALL2;
    ADC2_CR2 &= ~(ADC_CR2_DMA | ADC_CR2_DDS | ADC_CR2_EXTEN_RISING);
    ADC2_SR = 0;
    DMA2_S2PAR = ADC2_DR_ADDR;
    DMA2_S2M0AR = (uint32_t)(uintptr_t)sense_buf;
    DMA2_S2NDTR = 16u;
    DMA2_S2CR = DMA_SCR_CHSEL(1) | DMA_SCR_CIRC | DMA_SCR_MINC | DMA_SCR_PSIZE_16 |
                DMA_SCR_MSIZE_16 | DMA_SCR_PL_HIGH;
    DMA2_S2CR |= DMA_SCR_EN;
    ADC2_CR2 |= ADC_CR2_DMA | ADC_CR2_DDS | ADC_CR2_EXTSEL_TIM2_TRGO | ADC_CR2_EXTEN_RISING;
}
#endif

void board_timer_start(uint32_t period_us)
{
    board_timer_stop();
    ppy_fault_arm(&sensor_fault); /* the ADC and DMA are re-armed below: the recovery */
#ifdef SAMPLE_FROM_SYSTICK
    systick_program(period_us);
    ppy_latch_arm(&latch, board_micros(), period_us);
    systick_sampling = 1;
#else
#ifndef BOARD_LOOPBACK
    adc_dma_arm();
#endif
    TIM2_PSC = TIM_CLK_HZ / 1000000u - 1u; /* 1 MHz */
    TIM2_ARR = period_us - 1u;
    TIM2_CNT = 0;
    TIM2_CR2 = 0;            /* no trigger output while UG loads the prescaler */
    TIM2_CR1 = TIM_CR1_URS;  /* ... nor an update interrupt */
    TIM2_EGR = TIM_EGR_UG;
    TIM2_SR = 0;
    ppy_latch_arm(&latch, board_micros(), period_us);
#ifdef BOARD_LOOPBACK
    TIM2_DIER = TIM_DIER_UIE;
#else
    TIM2_CR2 = TIM_CR2_MMS_UPDATE; /* each update event starts the ADC sequence */
#endif
    TIM2_CR1 = TIM_CR1_URS | TIM_CR1_CEN;
#endif
}

void board_timer_stop(void)
{
#ifdef SAMPLE_FROM_SYSTICK
    if (systick_sampling) {
        systick_sampling = 0;
        systick_program(1000u);
    }
#else
    TIM2_CR1 = 0;
    TIM2_DIER = 0;
    TIM2_SR = 0;
#endif
}

int board_take_sample(uint32_t *t_us, int32_t *y, int *overrange, uint32_t *missed_before)
{
    ppy_latched_t s;
    if (!ppy_latch_take(&latch, &s)) {
        return 0;
    }
    *t_us = s.t_us;
    *y = s.y;
    *overrange = s.overrange;
    *missed_before = s.missed_before;
    return 1;
}

/* ------------------------------------------------------------------ watchdog, faults */

/* LSI ~32 kHz / 32 = 1 kHz; 50 counts: a loop that stops for ~50 ms (34-94 ms over the LSI's
 * spread) resets the chip, and at reset the enable pin's pull-down turns the stage off. */
static void iwdg_init(void)
{
    IWDG_KR = IWDG_KEY_START;
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = 3u;
    IWDG_RLR = 50u;
    (void)wait_bits(&IWDG_SR, 3u, 0u, 100000u);
    IWDG_KR = IWDG_KEY_KICK;
}

void board_watchdog_kick(void)
{
    IWDG_KR = IWDG_KEY_KICK;
}

/* Any fault: the stage off and the DAC at its zero first, then a reset. */
static void fail_safe_reset(void)
{
    gpio_write(GPIOA_BASE, PIN_ENABLE, 0);
#ifndef BOARD_LOOPBACK
    DAC_DHR12R1 = (uint32_t)dac_table.zero_code;
#endif
    SCB_AIRCR = SCB_AIRCR_RESET;
    for (;;) {
    }
}

void board_fault_handler(void)
{
    fail_safe_reset();
}

ppy_span_t board_span_now(void)
{
    return ppy_span_take(board_cycles, &isr_cycles_total);
}

void board_stats(board_stats_t *out)
{
    __asm__ __volatile__("cpsid i" ::: "memory");
    out->isr_max_cycles = isr_max_cycles;
    out->isr_late_max_us = isr_late_max_us;
    /* The worst cases start again: each stats line covers the time since the one before. */
    isr_max_cycles = 0;
    isr_late_max_us = 0;
    __asm__ __volatile__("cpsie i" ::: "memory");
    out->latch_missed = latch.missed_total;
    out->rx_overruns = rx_overruns + rx_ring.dropped;
    out->rx_line_errors = rx_line_errors;
    out->tx_dropped = tx_ring.dropped;
    out->adc_faults = sensor_fault.count;
}

void board_idle(void)
{
    __asm__ __volatile__("cpsid i" ::: "memory");
    if (ppy_ring_used(&rx_ring) == 0u && latch.head == latch.tail) {
        __asm__ __volatile__("wfi"); /* a pending interrupt still wakes it */
    }
    __asm__ __volatile__("cpsie i" ::: "memory");
}

/* ------------------------------------------------------------------ start-up */

void board_init(void)
{
    /* The enable pin first: driven low before anything else can happen. */
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOAEN | RCC_AHB1ENR_GPIOBEN | RCC_AHB1ENR_DMA2EN;
    (void)RCC_AHB1ENR;
    gpio_write(GPIOA_BASE, PIN_ENABLE, 0);
    gpio_mode(GPIOA_BASE, PIN_ENABLE, GPIO_MODE_OUTPUT);
    gpio_write(GPIOA_BASE, PIN_LED, 0);
    gpio_mode(GPIOA_BASE, PIN_LED, GPIO_MODE_OUTPUT);
    reset_flags = RCC_CSR;
    RCC_CSR |= RCC_CSR_RMVF;
    iwdg_init();
#ifndef BOARD_QEMU
    bor_init();
    clock_init();
#else
    on_hse = 1; /* QEMU's fixed 168 MHz stands for a running HSE */
#endif
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_USART2EN | RCC_APB1ENR_DACEN;
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN | RCC_APB2ENR_ADC1EN | RCC_APB2ENR_ADC2EN;
    (void)RCC_APB2ENR;

    cal_init(); /* the DAC's zero code below is the calibration's */

    /* The DAC's zero code loaded before the channel is enabled (with no trigger the holding
     * register reaches the output register one APB1 clock after the write), so its output
     * never starts at code 0 (-1.5 V through the stage); written again once enabled. PA4
     * analog. The stage is off and the shunt closed meanwhile: PA8 is low. */
    gpio_mode(GPIOA_BASE, 4u, GPIO_MODE_ANALOG);
    board_dac_write_uv(0);
    (void)DAC_CR;
    DAC_CR = PPY_DAC_CR_CH1; /* buffer off: the follower U4B takes the unbuffered output */
    board_dac_write_uv(0);

    /* Sensor alarm: input with pull-down, so an unwired or unplugged alarm reads as a fault;
     * the sensor's "OK" output drives it high through an optocoupler (docs/rig/). */
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~(3u << (2u * PIN_ALARM))) |
                             (2u << (2u * PIN_ALARM));
    gpio_mode(GPIOB_BASE, PIN_ALARM, GPIO_MODE_INPUT);

    (void)ppy_ring_init(&rx_ring, rx_mem, sizeof rx_mem);
    (void)ppy_ring_init(&tx_ring, tx_mem, sizeof tx_mem);
    (void)ppy_ring_init(&dbg_ring, dbg_mem, sizeof dbg_mem);
    gpio_af(GPIOA_BASE, 2u, 7u); /* USART2 TX */
    gpio_af(GPIOA_BASE, 3u, 7u); /* USART2 RX */
    GPIO_PUPDR(GPIOA_BASE) = (GPIO_PUPDR(GPIOA_BASE) & ~(3u << 6)) | (1u << 6); /* idle high */
    gpio_af(GPIOA_BASE, 9u, 7u); /* USART1 TX */
    usart_init(USART2_BASE, BRR_OF(PCLK1_HZ, BAUD),
               USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE);
    usart_init(USART1_BASE, BRR_OF(PCLK2_HZ, DEBUG_BAUD), USART_CR1_TE);

#ifdef BOARD_LOOPBACK
    (void)ppy_fxplant_init(&plant, &plant_params);
#else
    adc_init();
#endif
    cycles_init();

    /* SysTick highest (board_micros relies on it), then sampling, then the serial ports. */
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu);
    systick_program(1000u);
#ifdef BOARD_LOOPBACK
    nvic_enable(IRQ_TIM2, 1u);
#else
    nvic_enable(IRQ_DMA2_STREAM0, 1u);
    nvic_enable(IRQ_ADC, 1u);
#endif
    nvic_enable(IRQ_USART2, 2u);
    nvic_enable(IRQ_USART1, 3u);
}
