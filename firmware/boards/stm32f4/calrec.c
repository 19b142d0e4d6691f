#include "calrec.h"

#include <stddef.h>
#include <string.h>

static void put32(uint8_t *p, uint32_t x)
{
    p[0] = (uint8_t)x;
    p[1] = (uint8_t)(x >> 8);
    p[2] = (uint8_t)(x >> 16);
    p[3] = (uint8_t)(x >> 24);
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

#define OFF_RECORD 12u
#define OFF_CRC (PPY_CALREC_BYTES - 4u)

void ppy_calrec_encode(const ppy_cal_record_t *r, uint32_t seq, uint8_t out[PPY_CALREC_BYTES])
{
    memset(out, 0, PPY_CALREC_BYTES);
    put32(out, PPY_CALREC_MAGIC);
    put32(out + 4, PPY_CAL_LAYOUT);
    put32(out + 8, seq);
    ppy_cal_record_put(out + OFF_RECORD, r);
    put32(out + OFF_CRC, ppy_crc32c(out, OFF_CRC));
}

int ppy_calrec_decode(const uint8_t rec[PPY_CALREC_BYTES], ppy_cal_record_t *r, uint32_t *seq)
{
    if (get32(rec) != PPY_CALREC_MAGIC || get32(rec + 4) != PPY_CAL_LAYOUT ||
        get32(rec + OFF_CRC) != ppy_crc32c(rec, OFF_CRC)) {
        return 0;
    }
    ppy_cal_record_get(rec + OFF_RECORD, r);
    *seq = get32(rec + 8);
    return 1;
}

static int erased(const uint8_t *p, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; i++) {
        if (p[i] != 0xFFu) {
            return 0;
        }
    }
    return 1;
}

void ppy_calrec_scan(const uint8_t *sector, uint32_t sector_bytes, ppy_cal_scan_t *out)
{
    uint32_t s;
    memset(out, 0, sizeof *out);
    out->slots = sector_bytes / PPY_CALREC_BYTES;
    for (s = 0; s < out->slots; s++) {
        const uint8_t *rec = sector + (size_t)s * PPY_CALREC_BYTES;
        ppy_cal_record_t v;
        uint32_t seq;
        if (erased(rec, PPY_CALREC_BYTES)) {
            continue;
        }
        out->next_free = s + 1u;
        if (!ppy_calrec_decode(rec, &v, &seq)) {
            out->damaged++; /* a write cut short, or a layout this firmware does not read */
            continue;
        }
        out->valid++;
        /* Newest by sequence, not by place: after an erase the newest is in slot 0. */
        if (!out->found || seq > out->seq) {
            out->found = 1;
            out->v = v;
            out->seq = seq;
            out->slot = s;
        }
    }
}

uint32_t ppy_calrec_load(const ppy_cal_scan_t *sc, const ppy_cal_bounds_t *b,
                         const ppy_cal_record_t *build, ppy_cal_record_t *out)
{
    uint32_t bad;
    *out = *build;
    if (!sc->found) {
        return PPY_CALREC_NO_RECORD;
    }
    /* Only the newest counts: an older record was replaced on purpose, and falling back to
     * it would apply a calibration nobody asked for. */
    bad = ppy_cal_check(&sc->v, b);
    if (bad == 0u) {
        *out = sc->v;
    }
    return bad;
}

static int same(const ppy_cal_record_t *a, const ppy_cal_record_t *b)
{
    uint8_t x[PPY_CAL_RECORD_LEN], y[PPY_CAL_RECORD_LEN];
    ppy_cal_record_put(x, a);
    ppy_cal_record_put(y, b);
    return memcmp(x, y, sizeof x) == 0;
}

int ppy_calrec_store(const ppy_cal_flash_t *f, const ppy_cal_record_t *v,
                     const ppy_cal_bounds_t *b, uint32_t *seq)
{
    ppy_cal_scan_t sc;
    uint8_t rec[PPY_CALREC_BYTES];
    uint32_t new_seq, slot;
    int was_erased = 0;
    if (ppy_cal_check(v, b) != 0u) {
        return PPY_CALREC_E_BOUNDS;
    }
    ppy_calrec_scan(f->sector, f->sector_bytes, &sc);
    /* (2^32 records would take a sector's 10 000 erase cycles two hundred times over.) */
    new_seq = sc.found ? sc.seq + 1u : 1u;
    slot = sc.next_free;
    if (slot >= sc.slots) {
        /* Full: erased, the new record first. Until it is written a reset would find no
         * record and apply the build's values (one sector holds no copy across its erase). */
        if (!f->erase(f->ctx) || !erased(f->sector, f->sector_bytes)) {
            return PPY_CALREC_E_ERASE;
        }
        slot = 0;
        was_erased = 1;
    }
    ppy_calrec_encode(v, new_seq, rec);
    if (!f->program(f->ctx, slot * PPY_CALREC_BYTES, rec, PPY_CALREC_BYTES)) {
        return PPY_CALREC_E_PROGRAM;
    }
    ppy_calrec_scan(f->sector, f->sector_bytes, &sc);
    if (!sc.found || sc.slot != slot || sc.seq != new_seq || !same(&sc.v, v)) {
        return PPY_CALREC_E_PROGRAM;
    }
    if (seq != NULL) {
        *seq = new_seq;
    }
    return was_erased ? PPY_CALREC_STORED_ERASED : PPY_CALREC_STORED;
}
