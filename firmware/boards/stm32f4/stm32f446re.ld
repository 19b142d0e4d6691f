/* STM32F446RE (Nucleo-F446RE): 512 KiB flash, 128 KiB SRAM. The image may use sectors 0-6
 * (384 KiB); sector 7 (0x08060000, 128 KiB) holds the calibration records (calrec.h). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 384K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}
INCLUDE sections.ld
