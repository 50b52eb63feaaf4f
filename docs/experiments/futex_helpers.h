/*
 * What the hand-off programs of this folder share: a clock, the two futex calls on a word of
 * a shared mapping, and the slot size that keeps their words on lines of their own.
 */
#ifndef VTOLFLOCK_FUTEX_HELPERS_H
#define VTOLFLOCK_FUTEX_HELPERS_H

#define _GNU_SOURCE
#include <linux/futex.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdio.h>
#include <sys/mman.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>

/* One slot per cache line pair, so that no two processes' words share a line. */
#define SLOT_WORDS 32

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

/* Sleeps while *w is `seen` (a wake-up, a change or a signal returns). */
static void futex_wait(_Atomic unsigned *w, unsigned seen) {
    syscall(SYS_futex, w, FUTEX_WAIT, seen, NULL, NULL, 0);
}

/* Wakes up to `count` sleepers of *w. */
static void futex_wake(_Atomic unsigned *w, int count) {
    syscall(SYS_futex, w, FUTEX_WAKE, count, NULL, NULL, 0);
}

/* `slots` slots of SLOT_WORDS words, shared with the children forked after; NULL on failure. */
static _Atomic unsigned *map_slots(size_t slots) {
    size_t bytes = slots * SLOT_WORDS * sizeof(unsigned);
    void *p = mmap(NULL, bytes, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    if (p == MAP_FAILED) {
        perror("mmap");
        return NULL;
    }
    return p;
}

/* Pins the caller (and the children it forks after) to `cpu`; 0 on success. */
static int pin_to(int cpu) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    if (sched_setaffinity(0, sizeof set, &set) != 0) {
        perror("sched_setaffinity");
        return -1;
    }
    return 0;
}

#endif
