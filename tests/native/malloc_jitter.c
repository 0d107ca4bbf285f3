/*
 * malloc_jitter.c - an LD_PRELOAD shim that moves every heap block by a multiple of 16 bytes.
 *
 * Why: the AVX2/AVX-512 builds of ProxSuite 0.8 allocate the dense QP workspace only 16-byte
 * aligned (Alloc<SimdAlignedSystemAlloc>::min_align in proxsuite/linalg/dense/ldlt.hpp) while
 * their kernels use 32/64-byte packets, so a solve's rounding depended on where malloc put the
 * workspace modulo 64, i.e. on the process's heap history, and two runs of the same scenario in
 * two processes gave different trajectory.csv files (issue 9). vampc loads ProxSuite's portable
 * build instead (vampc/controllers/mpc/qp.py). tests/test_reproducibility.py runs the CLI under
 * this shim with different offsets and checks that the logs are still identical: without the
 * fix they are not.
 *
 * What: every block that asks for at most 16-byte alignment (malloc, calloc, realloc, C++
 * operator new through malloc, memalign/posix_memalign/aligned_alloc with alignment <= 16) is
 * carved from a 64-byte-aligned glibc block at base + OFFSET, OFFSET in {16, 32, 48, 64}, so the
 * 16-byte guarantee of malloc holds and only the address modulo 64 changes. Larger alignment
 * requests are honoured exactly (the block starts at base + alignment). The glibc base pointer
 * is kept at p[-1] and the requested size at p[-2].
 *
 *   MALLOC_JITTER_OFFSET=B   every block at base + B (B = 16, 32, 48 or 64 bytes);
 *   MALLOC_JITTER_SEED=S     each block's offset drawn from {16, 32, 48, 64} by a xorshift
 *                            generator seeded with S (used if MALLOC_JITTER_OFFSET is unset).
 *
 * Build: cc -O2 -shared -fPIC -o malloc_jitter.so malloc_jitter.c   (glibc only)
 */
#define _GNU_SOURCE
#include <errno.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

extern void *__libc_memalign(size_t alignment, size_t size);
extern void __libc_free(void *block);

#define BASE_ALIGN 64u

static int initialised = 0;
static unsigned fixed_steps = 0; /* 1..4 when MALLOC_JITTER_OFFSET is set, else 0 */
static uint64_t state = 88172645463325252ull;

static void init(void) {
    const char *offset = getenv("MALLOC_JITTER_OFFSET");
    const char *seed = getenv("MALLOC_JITTER_SEED");
    if (offset != NULL) {
        unsigned long bytes = strtoul(offset, NULL, 10);
        if (bytes >= 16 && bytes <= BASE_ALIGN && bytes % 16 == 0) fixed_steps = (unsigned)(bytes / 16);
    }
    if (seed != NULL) state = strtoull(seed, NULL, 10) * 2654435761ull + 1ull;
    initialised = 1;
}

/* Offset of the next block in units of 16 bytes, 1..4. */
static unsigned next_steps(void) {
    if (!initialised) init();
    if (fixed_steps) return fixed_steps;
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return 1u + (unsigned)(state % 4u);
}

static void *place(size_t alignment, size_t size) {
    char *base, *user;
    if (alignment <= 16) {
        base = __libc_memalign(BASE_ALIGN, size + BASE_ALIGN);
        if (base == NULL) return NULL;
        user = base + 16u * next_steps();
    } else {
        if (size > SIZE_MAX - alignment) return NULL;
        base = __libc_memalign(alignment, size + alignment);
        if (base == NULL) return NULL;
        user = base + alignment;
    }
    ((void **)user)[-1] = base;
    ((size_t *)user)[-2] = size;
    return user;
}

void *malloc(size_t size) {
    if (size > SIZE_MAX - BASE_ALIGN) { errno = ENOMEM; return NULL; }
    return place(16, size);
}

void free(void *p) {
    if (p != NULL) __libc_free(((void **)p)[-1]);
}

void *calloc(size_t count, size_t size) {
    if (size != 0 && count > (SIZE_MAX - BASE_ALIGN) / size) { errno = ENOMEM; return NULL; }
    void *p = place(16, count * size);
    if (p != NULL) memset(p, 0, count * size);
    return p;
}

void *realloc(void *p, size_t size) {
    if (p == NULL) return malloc(size);
    if (size == 0) { free(p); return NULL; }
    size_t old = ((size_t *)p)[-2];
    void *q = malloc(size);
    if (q != NULL) {
        memcpy(q, p, old < size ? old : size);
        free(p);
    }
    return q;
}

void *memalign(size_t alignment, size_t size) {
    if (size > SIZE_MAX - BASE_ALIGN - alignment) { errno = ENOMEM; return NULL; }
    return place(alignment, size);
}

void *aligned_alloc(size_t alignment, size_t size) { return memalign(alignment, size); }

int posix_memalign(void **out, size_t alignment, size_t size) {
    if (alignment < sizeof(void *) || (alignment & (alignment - 1)) != 0) return EINVAL;
    void *p = memalign(alignment, size);
    if (p == NULL) return ENOMEM;
    *out = p;
    return 0;
}

void *valloc(size_t size) { return memalign(4096, size); }

void *pvalloc(size_t size) { return memalign(4096, (size + 4095) & ~(size_t)4095); }

size_t malloc_usable_size(void *p) { return p != NULL ? ((size_t *)p)[-2] : 0; }
