/* A NumPy data-memory handler (NEP 49) that counts the array buffers NumPy allocates:
 * installed with PyDataMem_SetHandler by benchmarks/run.py to measure how many arrays a
 * master-loop step creates. It allocates with the C library and counts each call. */
#include <stdint.h>
#include <stdlib.h>

typedef struct {
    void *ctx;
    void *(*malloc)(void *ctx, size_t size);
    void *(*calloc)(void *ctx, size_t nelem, size_t elsize);
    void *(*realloc)(void *ctx, void *ptr, size_t new_size);
    void (*free)(void *ctx, void *ptr, size_t size);
} PyDataMemAllocator;

typedef struct {
    char name[127];
    uint8_t version;
    PyDataMemAllocator allocator;
} PyDataMem_Handler;

int64_t cv_allocations = 0;

static void *c_malloc(void *ctx, size_t size) { (void)ctx; cv_allocations++; return malloc(size ? size : 1); }
static void *c_calloc(void *ctx, size_t n, size_t s) { (void)ctx; cv_allocations++; return calloc(n ? n : 1, s ? s : 1); }
static void *c_realloc(void *ctx, void *p, size_t s) { (void)ctx; cv_allocations++; return realloc(p, s ? s : 1); }
static void c_free(void *ctx, void *p, size_t s) { (void)ctx; (void)s; free(p); }

PyDataMem_Handler cv_counting_handler = {"cladp_counting_allocator", 1, {NULL, c_malloc, c_calloc, c_realloc, c_free}};
