/*
 * Start-up for the STM32F4: the vector table, the reset handler (.data copied from flash,
 * .bss zeroed, then main) and the fault handlers. Every fault and every interrupt without a
 * handler of its own ends in board_fault_handler(): the stage off, then a reset.
 */
#include <stdint.h>

#include "regs.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void board_fault_handler(void);

void Reset_Handler(void);
void Default_Handler(void);
#define HANDLER(name) void name(void) __attribute__((weak, alias("Default_Handler")))
HANDLER(NMI_Handler);
HANDLER(HardFault_Handler);
HANDLER(MemManage_Handler);
HANDLER(BusFault_Handler);
HANDLER(UsageFault_Handler);
HANDLER(SVC_Handler);
HANDLER(DebugMon_Handler);
HANDLER(PendSV_Handler);
HANDLER(SysTick_Handler);
HANDLER(TIM2_IRQHandler);
HANDLER(USART1_IRQHandler);
HANDLER(USART2_IRQHandler);
HANDLER(DMA2_Stream0_IRQHandler);
HANDLER(ADC_IRQHandler);

typedef union {
    void (*handler)(void);
    uint32_t *stack;
} vector_t;

/* 16 system exceptions, then the interrupts up to the F446's last (97). An interrupt this
 * firmware never enables has a zero entry: taking it would fault, and the fault is safe. */
__attribute__((section(".isr_vector"), used)) const vector_t vector_table[16 + 98] = {
    [0] = {.stack = &_estack},
    [1] = {.handler = Reset_Handler},
    [2] = {.handler = NMI_Handler},
    [3] = {.handler = HardFault_Handler},
    [4] = {.handler = MemManage_Handler},
    [5] = {.handler = BusFault_Handler},
    [6] = {.handler = UsageFault_Handler},
    [11] = {.handler = SVC_Handler},
    [12] = {.handler = DebugMon_Handler},
    [14] = {.handler = PendSV_Handler},
    [15] = {.handler = SysTick_Handler},
    [16 + IRQ_TIM2] = {.handler = TIM2_IRQHandler},
    [16 + IRQ_USART1] = {.handler = USART1_IRQHandler},
    [16 + IRQ_USART2] = {.handler = USART2_IRQHandler},
    [16 + IRQ_DMA2_STREAM0] = {.handler = DMA2_Stream0_IRQHandler},
    [16 + IRQ_ADC] = {.handler = ADC_IRQHandler},
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    SCB_VTOR = (uint32_t)(uintptr_t)vector_table;
    (void)main();
    board_fault_handler(); /* main never returns */
}

void Default_Handler(void)
{
    board_fault_handler();
}
