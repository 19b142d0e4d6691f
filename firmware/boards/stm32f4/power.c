#include "power.h"

const char *ppy_reset_cause(uint32_t csr)
{
    if (csr & PPY_CSR_PORRSTF) {
        return "power-on";
    }
    if (csr & PPY_CSR_BORRSTF) {
        return "brown-out";
    }
    if (csr & PPY_CSR_IWDGRSTF) {
        return "independent watchdog";
    }
    if (csr & PPY_CSR_WWDGRSTF) {
        return "window watchdog";
    }
    if (csr & PPY_CSR_LPWRRSTF) {
        return "low-power (Stop or Standby entered)";
    }
    if (csr & PPY_CSR_SFTRSTF) {
        return "software (fault handler, BOR level programmed, or debugger)";
    }
    if (csr & PPY_CSR_PINRSTF) {
        return "reset pin";
    }
    return "unknown (no flag set)";
}

int ppy_bor_is_level3(uint32_t optcr, uint32_t *want)
{
    *want = (optcr & ~PPY_OPTCR_BOR_LEV_MASK) | PPY_OPTCR_BOR_LEV3;
    return (optcr & PPY_OPTCR_BOR_LEV_MASK) == PPY_OPTCR_BOR_LEV3;
}
