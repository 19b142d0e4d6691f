/*
 * The STM32F4 registers this port uses, written out from the reference manuals (RM0090 for
 * the F405, RM0390 for the F446: the same addresses and bits for everything here) and the
 * Cortex-M4 system registers (ARMv7-M). No vendor header: only what the port touches.
 */
#ifndef PPY_STM32F4_REGS_H
#define PPY_STM32F4_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))
#define REG8(addr) (*(volatile uint8_t *)(addr))

/* RCC: reset and clock control */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04u)
#define RCC_CFGR REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40u)
#define RCC_APB2ENR REG32(RCC_BASE + 0x44u)
#define RCC_CSR REG32(RCC_BASE + 0x74u)
#define RCC_CR_HSION (1u << 0)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_HSEBYP (1u << 18)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIOAEN (1u << 0)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_AHB1ENR_DMA2EN (1u << 22)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_USART2EN (1u << 17)
#define RCC_APB1ENR_PWREN (1u << 28)
#define RCC_APB1ENR_DACEN (1u << 29)
#define RCC_APB2ENR_USART1EN (1u << 4)
#define RCC_APB2ENR_ADC1EN (1u << 8)
#define RCC_APB2ENR_ADC2EN (1u << 9)
#define RCC_CSR_LSION (1u << 0)
#define RCC_CSR_LSIRDY (1u << 1)
#define RCC_CSR_RMVF (1u << 24)
#define RCC_CSR_BORRSTF (1u << 25)
#define RCC_CSR_PINRSTF (1u << 26)
#define RCC_CSR_PORRSTF (1u << 27)
#define RCC_CSR_SFTRSTF (1u << 28)
#define RCC_CSR_IWDGRSTF (1u << 29)
#define RCC_CSR_WWDGRSTF (1u << 30)

/* Flash interface */
#define FLASH_ACR REG32(0x40023C00u)
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)
#define FLASH_KEYR REG32(0x40023C04u)
#define FLASH_KEY1 0x45670123u
#define FLASH_KEY2 0xCDEF89ABu
#define FLASH_CR REG32(0x40023C10u)
#define FLASH_CR_PG (1u << 0)
#define FLASH_CR_SER (1u << 1)
#define FLASH_CR_SNB(n) ((uint32_t)(n) << 3)
#define FLASH_CR_PSIZE_X32 (2u << 8) /* 32-bit parallelism: 2.7 ... 3.6 V */
#define FLASH_CR_STRT (1u << 16)
#define FLASH_CR_LOCK (1u << 31)
#define FLASH_SR_ERRORS 0xF2u /* OPERR, WRPERR, PGAERR, PGPERR, PGSERR */
#define FLASH_ACR_DCRST (1u << 12)
#define FLASH_OPTKEYR REG32(0x40023C08u)
#define FLASH_SR REG32(0x40023C0Cu)
#define FLASH_OPTCR REG32(0x40023C14u)
#define FLASH_OPTKEY1 0x08192A3Bu
#define FLASH_OPTKEY2 0x4C5D6E7Fu
#define FLASH_SR_BSY (1u << 16)
#define FLASH_OPTCR_OPTLOCK (1u << 0)
#define FLASH_OPTCR_OPTSTRT (1u << 1)

/* GPIO */
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIO_MODER(b) REG32((b) + 0x00u)
#define GPIO_OTYPER(b) REG32((b) + 0x04u)
#define GPIO_OSPEEDR(b) REG32((b) + 0x08u)
#define GPIO_PUPDR(b) REG32((b) + 0x0Cu)
#define GPIO_IDR(b) REG32((b) + 0x10u)
#define GPIO_BSRR(b) REG32((b) + 0x18u)
#define GPIO_AFR(b, n) REG32((b) + 0x20u + 4u * (n)) /* n = 0: pins 0-7, 1: pins 8-15 */
#define GPIO_MODE_INPUT 0u
#define GPIO_MODE_OUTPUT 1u
#define GPIO_MODE_AF 2u
#define GPIO_MODE_ANALOG 3u

/* USART1 (APB2) and USART2 (APB1) */
#define USART1_BASE 0x40011000u
#define USART2_BASE 0x40004400u
#define USART_SR(b) REG32((b) + 0x00u)
#define USART_DR(b) REG32((b) + 0x04u)
#define USART_BRR(b) REG32((b) + 0x08u)
#define USART_CR1(b) REG32((b) + 0x0Cu)
#define USART_CR3(b) REG32((b) + 0x14u)
#define USART_SR_PE (1u << 0)
#define USART_SR_FE (1u << 1)
#define USART_SR_NE (1u << 2)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

/* TIM2: 32-bit general-purpose timer (APB1) */
#define TIM2_BASE 0x40000000u
#define TIM2_CR1 REG32(TIM2_BASE + 0x00u)
#define TIM2_CR2 REG32(TIM2_BASE + 0x04u)
#define TIM2_DIER REG32(TIM2_BASE + 0x0Cu)
#define TIM2_SR REG32(TIM2_BASE + 0x10u)
#define TIM2_EGR REG32(TIM2_BASE + 0x14u)
#define TIM2_CNT REG32(TIM2_BASE + 0x24u)
#define TIM2_PSC REG32(TIM2_BASE + 0x28u)
#define TIM2_ARR REG32(TIM2_BASE + 0x2Cu)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_URS (1u << 2)
#define TIM_CR2_MMS_UPDATE (2u << 4)
#define TIM_DIER_UIE (1u << 0)
#define TIM_SR_UIF (1u << 0)
#define TIM_EGR_UG (1u << 0)

/* ADC1 and the ADC common registers (APB2) */
#define ADC1_BASE 0x40012000u
#define ADC1_SR REG32(ADC1_BASE + 0x00u)
#define ADC1_CR1 REG32(ADC1_BASE + 0x04u)
#define ADC1_CR2 REG32(ADC1_BASE + 0x08u)
#define ADC1_SMPR2 REG32(ADC1_BASE + 0x10u)
#define ADC1_SQR1 REG32(ADC1_BASE + 0x2Cu)
#define ADC1_SQR2 REG32(ADC1_BASE + 0x30u)
#define ADC1_SQR3 REG32(ADC1_BASE + 0x34u)
#define ADC1_DR_ADDR (ADC1_BASE + 0x4Cu)
#define ADC2_BASE 0x40012100u /* the output sense (board.h) */
#define ADC2_SR REG32(ADC2_BASE + 0x00u)
#define ADC2_CR1 REG32(ADC2_BASE + 0x04u)
#define ADC2_CR2 REG32(ADC2_BASE + 0x08u)
#define ADC2_SMPR2 REG32(ADC2_BASE + 0x10u)
#define ADC2_SQR1 REG32(ADC2_BASE + 0x2Cu)
#define ADC2_SQR2 REG32(ADC2_BASE + 0x30u)
#define ADC2_SQR3 REG32(ADC2_BASE + 0x34u)
#define ADC2_DR_ADDR (ADC2_BASE + 0x4Cu)
#define ADC_CCR REG32(0x40012300u + 0x04u)
#define ADC_SR_OVR (1u << 5)
#define ADC_CR1_SCAN (1u << 8)
#define ADC_CR1_OVRIE (1u << 26)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_DMA (1u << 8)
#define ADC_CR2_DDS (1u << 9)
#define ADC_CR2_EXTSEL_TIM2_TRGO (6u << 24)
#define ADC_CR2_EXTEN_RISING (1u << 28)
#define ADC_CCR_ADCPRE_DIV4 (1u << 16)

/* DMA2 stream 0 (ADC1 is its channel 0) */
#define DMA2_BASE 0x40026400u
#define DMA2_LISR REG32(DMA2_BASE + 0x00u)
#define DMA2_LIFCR REG32(DMA2_BASE + 0x08u)
#define DMA2_S0CR REG32(DMA2_BASE + 0x10u)
#define DMA2_S0NDTR REG32(DMA2_BASE + 0x14u)
#define DMA2_S0PAR REG32(DMA2_BASE + 0x18u)
#define DMA2_S0M0AR REG32(DMA2_BASE + 0x1Cu)
/* DMA2 stream 2 (ADC2 is its channel 1) */
#define DMA2_S2CR REG32(DMA2_BASE + 0x40u)
#define DMA2_S2NDTR REG32(DMA2_BASE + 0x44u)
#define DMA2_S2PAR REG32(DMA2_BASE + 0x48u)
#define DMA2_S2M0AR REG32(DMA2_BASE + 0x4Cu)
#define DMA_SCR_CHSEL(n) ((uint32_t)(n) << 25)
#define DMA_LISR_DMEIF2 (1u << 18)
#define DMA_LISR_TEIF2 (1u << 19)
#define DMA_LIFCR_ALL2 (0x3Du << 16) /* every flag of stream 2 */
#define DMA_SCR_EN (1u << 0)
#define DMA_SCR_DMEIE (1u << 1)
#define DMA_SCR_TEIE (1u << 2)
#define DMA_SCR_TCIE (1u << 4)
#define DMA_SCR_CIRC (1u << 8)
#define DMA_SCR_MINC (1u << 10)
#define DMA_SCR_PSIZE_16 (1u << 11)
#define DMA_SCR_MSIZE_16 (1u << 13)
#define DMA_SCR_PL_HIGH (2u << 16)
#define DMA_LISR_DMEIF0 (1u << 2)
#define DMA_LISR_TEIF0 (1u << 3)
#define DMA_LISR_TCIF0 (1u << 5)
#define DMA_LIFCR_ALL0 0x3Du /* every flag of stream 0 */

/* DAC (APB1) */
#define DAC_BASE 0x40007400u
#define DAC_CR REG32(DAC_BASE + 0x00u)
#define DAC_DHR12R1 REG32(DAC_BASE + 0x08u)
#define DAC_DOR1 REG32(DAC_BASE + 0x2Cu)
#define DAC_CR_EN1 (1u << 0)

/* Independent watchdog (clocked by the LSI, ~32 kHz) */
#define IWDG_KR REG32(0x40003000u)
#define IWDG_PR REG32(0x40003004u)
#define IWDG_RLR REG32(0x40003008u)
#define IWDG_SR REG32(0x4000300Cu)
#define IWDG_KEY_UNLOCK 0x5555u
#define IWDG_KEY_START 0xCCCCu
#define IWDG_KEY_KICK 0xAAAAu

/* Cortex-M4 system registers */
#define SYST_CSR REG32(0xE000E010u)
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE_CPU (1u << 2)
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_ICER(n) REG32(0xE000E180u + 4u * (n))
#define NVIC_IPR(irq) REG8(0xE000E400u + (irq))
#define SCB_ICSR REG32(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SCB_VTOR REG32(0xE000ED08u)
#define SCB_AIRCR REG32(0xE000ED0Cu)
#define SCB_SHPR3 REG32(0xE000ED20u)
#define SCB_AIRCR_RESET (0x05FA0000u | (1u << 2)) /* VECTKEY | SYSRESETREQ */
#define DEMCR REG32(0xE000EDFCu)
#define DEMCR_TRCENA (1u << 24)
#define DWT_CTRL REG32(0xE0001000u)
#define DWT_CYCCNT REG32(0xE0001004u)
#define DWT_CTRL_CYCCNTENA (1u << 0)

/* Interrupt numbers (position in the vector table after the 16 system exceptions) */
#define IRQ_ADC 18u
#define IRQ_TIM2 28u
#define IRQ_USART1 37u
#define IRQ_USART2 38u
#define IRQ_DMA2_STREAM0 56u

#endif
