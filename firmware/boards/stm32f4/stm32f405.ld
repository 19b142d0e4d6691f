/* STM32F405xG, also QEMU's netduinoplus2: 1 MiB flash, 128 KiB SRAM (SRAM1 and SRAM2 in one
 * block; the 64 KiB CCM RAM is not used). */
/* The image may use sectors 0-10 (896 KiB); sector 11 (0x080E0000, 128 KiB) holds the
 * calibration records (calrec.h). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 896K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}
INCLUDE sections.ld
