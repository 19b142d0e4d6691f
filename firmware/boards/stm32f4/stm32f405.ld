/* STM32F405xG, also QEMU's netduinoplus2: 1 MiB flash, 128 KiB SRAM (SRAM1 and SRAM2 in one
 * block; the 64 KiB CCM RAM is not used). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}
INCLUDE sections.ld
