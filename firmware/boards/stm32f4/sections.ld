/* The sections of the STM32F4 port; the including script gives MEMORY (FLASH, RAM). */
ENTRY(Reset_Handler)

/* The stack grows down from the top of RAM; at least this much must stay free. */
_min_stack = 4K;
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .isr_vector : {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : {
        *(.ARM.exidx*)
    } > FLASH

    _sidata = LOADADDR(.data);
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        *(.ramfunc*) /* code that runs while the flash is busy (board.c's flash writes) */
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /* Neither loaded nor zeroed: kept across a reset (the QEMU build's calibration sector). */
    .noinit (NOLOAD) : {
        . = ALIGN(4);
        *(.noinit*)
        . = ALIGN(4);
        _enoinit = .;
    } > RAM

    ASSERT(_ebss + _min_stack <= _estack, "RAM: no room left for the stack")
    ASSERT(_enoinit + _min_stack <= _estack, "RAM: no room left for the stack")
}
