#include "ring.h"

int ppy_ring_init(ppy_ring_t *r, uint8_t *storage, uint32_t size)
{
    if (size < 2u || size > 0x80000000u || (size & (size - 1u)) != 0u) {
        return 0;
    }
    r->buf = storage;
    r->mask = size - 1u;
    r->head = 0;
    r->tail = 0;
    r->dropped = 0;
    return 1;
}

uint32_t ppy_ring_used(const ppy_ring_t *r)
{
    return r->head - r->tail; /* free-running indices: the difference wraps correctly */
}

uint32_t ppy_ring_free(const ppy_ring_t *r)
{
    return r->mask + 1u - ppy_ring_used(r);
}

int ppy_ring_put(ppy_ring_t *r, uint8_t byte)
{
    uint32_t h = r->head;
    if (h - r->tail > r->mask) {
        r->dropped++;
        return 0;
    }
    r->buf[h & r->mask] = byte;
    PPY_COMPILER_BARRIER();
    r->head = h + 1u;
    return 1;
}

int ppy_ring_put_all(ppy_ring_t *r, const uint8_t *p, size_t n)
{
    uint32_t h = r->head, i;
    if (n > (size_t)ppy_ring_free(r)) {
        r->dropped += (uint32_t)n;
        return 0;
    }
    for (i = 0; i < (uint32_t)n; i++) {
        r->buf[(h + i) & r->mask] = p[i];
    }
    PPY_COMPILER_BARRIER();
    r->head = h + (uint32_t)n;
    return 1;
}

int ppy_ring_get(ppy_ring_t *r, uint8_t *byte)
{
    uint32_t t = r->tail;
    if (r->head == t) {
        return 0;
    }
    *byte = r->buf[t & r->mask];
    PPY_COMPILER_BARRIER();
    r->tail = t + 1u;
    return 1;
}
