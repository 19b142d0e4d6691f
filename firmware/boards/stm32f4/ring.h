/*
 * A single-producer, single-consumer byte ring for an interrupt and the main loop: one side
 * only ever writes `head`, the other only `tail`, so neither needs to mask interrupts.
 * Host-tested in test/test_board.c.
 */
#ifndef PPY_RING_H
#define PPY_RING_H

#include <stddef.h>
#include <stdint.h>

/* Keeps the compiler from moving the data access past the index update (single core: no
 * hardware barrier is needed between an ISR and the loop on a Cortex-M4). */
#define PPY_COMPILER_BARRIER() __asm__ __volatile__("" ::: "memory")

typedef struct {
    uint8_t *buf;
    uint32_t mask;          /* size - 1, size a power of two */
    volatile uint32_t head; /* written by the producer only; free-running */
    volatile uint32_t tail; /* written by the consumer only; free-running */
    volatile uint32_t dropped; /* bytes (or whole frames' bytes) refused for want of room */
} ppy_ring_t;

/* size must be a power of two, 2 ... 2^31; 0 if it is not. */
int ppy_ring_init(ppy_ring_t *r, uint8_t *storage, uint32_t size);
uint32_t ppy_ring_used(const ppy_ring_t *r);
uint32_t ppy_ring_free(const ppy_ring_t *r);
/* Producer: one byte; 0 (and dropped counted) when full. */
int ppy_ring_put(ppy_ring_t *r, uint8_t byte);
/* Producer: all n bytes or none (a frame is never cut short); 0 and dropped += n if no room. */
int ppy_ring_put_all(ppy_ring_t *r, const uint8_t *p, size_t n);
/* Consumer: 1 and *byte when one was waiting. */
int ppy_ring_get(ppy_ring_t *r, uint8_t *byte);

#endif
