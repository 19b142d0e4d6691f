/*
 * Power and reset: why the chip last reset, from the RCC_CSR flags it kept, and the
 * brown-out level of the option bytes (docs/firmware.md, "Brown-out and the reset cause").
 * Pure logic; host-tested in test/test_board.c.
 */
#ifndef PPY_POWER_H
#define PPY_POWER_H

#include <stdint.h>

/* RCC_CSR's reset flags (RM0090 / RM0390 §6.3.21). */
#define PPY_CSR_BORRSTF (1u << 25)
#define PPY_CSR_PINRSTF (1u << 26)
#define PPY_CSR_PORRSTF (1u << 27)
#define PPY_CSR_SFTRSTF (1u << 28)
#define PPY_CSR_IWDGRSTF (1u << 29)
#define PPY_CSR_WWDGRSTF (1u << 30)
#define PPY_CSR_LPWRRSTF (1u << 31)

/* The reset cause of the flags in csr. A power-on sets POR, BOR and PIN together (the supply
 * rises through the BOR threshold, and every internal reset drives NRST): POR comes first, so
 * a power-on is not called a brown-out; BOR without POR is a dip below the BOR level that
 * did not reach the POR/PDR threshold; a watchdog or software reset sets PIN too. */
const char *ppy_reset_cause(uint32_t csr);

/* FLASH_OPTCR's BOR_LEV (bits 3:2): 00 = level 3, 2.70 ... 3.60 V; 11 (the factory value) = off,
 * the POR/PDR only (about 1.7 V). */
#define PPY_OPTCR_BOR_LEV_MASK (3u << 2)
#define PPY_OPTCR_BOR_LEV3 (0u << 2)
/* 1 if optcr already holds BOR level 3; otherwise *want is the value to program. */
int ppy_bor_is_level3(uint32_t optcr, uint32_t *want);

#endif
