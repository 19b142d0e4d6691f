/*
 * The calibration record stored on the board (docs/firmware.md, "Calibration stored on the
 * board"; the record of docs/protocol.md §15.1): every calibration value board.h has, the output
 * sense's zeros and scales, a sequence number and a CRC-32C, in 64-byte records written one after another into a flash sector the
 * image never reaches. The newest record whose CRC holds wins; one whose write was cut short
 * fails its CRC and leaves the one before in force; a full sector is erased and the new record
 * written first. The fields are checked against the same bounds board.h applies to a build
 * (ppy_cal_bounds_t, filled from board.h's CAL_* macros); a record that fails one is not used.
 * Pure logic over a sector given as memory and two flash operations; host-tested in
 * test/test_board.c against a simulated NOR flash (programming only clears bits).
 */
#ifndef PPY_CALREC_H
#define PPY_CALREC_H

#include <stdint.h>

#include "ppy_protocol.h" /* the record (ppy_cal_record_t), its bounds and check, CRC-32C */

#define PPY_CALREC_MAGIC 0x43595050u /* "PPYC", little-endian */
#define PPY_CALREC_BYTES 64u

/* The stored bytes: magic, layout (PPY_CAL_LAYOUT), sequence, the record's 34 bytes as CAL_SET
 * carries them, 14 bytes of zero, CRC-32C over everything before it; little-endian. */
void ppy_calrec_encode(const ppy_cal_record_t *r, uint32_t seq, uint8_t out[PPY_CALREC_BYTES]);
/* 1 and *r, *seq if rec holds a record of this layout whose CRC holds. */
int ppy_calrec_decode(const uint8_t rec[PPY_CALREC_BYTES], ppy_cal_record_t *r, uint32_t *seq);

/* What a sector holds. */
typedef struct {
    int found;           /* a record whose CRC holds */
    ppy_cal_record_t v;  /* the newest such (the highest sequence) */
    uint32_t seq;        /* its sequence */
    uint32_t slot;       /* and its slot */
    uint32_t valid;      /* records whose CRC holds */
    uint32_t damaged;    /* slots written (not all 0xFF) that hold no such record */
    uint32_t next_free;  /* the slot after the last written one; == slots when full */
    uint32_t slots;      /* sector bytes / PPY_CALREC_BYTES */
} ppy_cal_scan_t;

void ppy_calrec_scan(const uint8_t *sector, uint32_t sector_bytes, ppy_cal_scan_t *out);

/* The record in force at boot: the newest stored one if its fields pass b, else the build's
 * (*build). Returns PPY_CALREC_FROM_RECORD, PPY_CALREC_NO_RECORD, or the CAL_SET offset of the
 * newest record's first field out of its bound (the record is then not used at all). */
#define PPY_CALREC_FROM_RECORD 0u
#define PPY_CALREC_NO_RECORD 0xFFu
uint32_t ppy_calrec_load(const ppy_cal_scan_t *sc, const ppy_cal_bounds_t *b,
                         const ppy_cal_record_t *build, ppy_cal_record_t *out);

/* The flash under the sector: program n bytes at offset off (n a multiple of 4, the area
 * erased) and erase the whole sector; each returns 1 on success. */
typedef struct {
    const uint8_t *sector; /* the sector as memory, to read */
    uint32_t sector_bytes;
    void *ctx;
    int (*program)(void *ctx, uint32_t off, const uint8_t *p, uint32_t n);
    int (*erase)(void *ctx);
} ppy_cal_flash_t;

#define PPY_CALREC_STORED 0        /* written and read back as the newest */
#define PPY_CALREC_STORED_ERASED 1 /* the same, after the full sector was erased */
#define PPY_CALREC_E_BOUNDS -1     /* a field out of its bound: nothing written */
#define PPY_CALREC_E_ERASE -2      /* the erase failed */
#define PPY_CALREC_E_PROGRAM -3    /* the write failed or did not read back as the newest */

/* Append *v as the newest record (the sequence after the highest in the sector), erasing a
 * full sector first; the values are checked against b before anything is written. On
 * success *seq (if not NULL) is the new record's sequence. */
int ppy_calrec_store(const ppy_cal_flash_t *f, const ppy_cal_record_t *v,
                     const ppy_cal_bounds_t *b, uint32_t *seq);

#endif
