/*
 * What the hand-off programs of this folder share: a clock, the two futex calls on a word of
 * a shared mapping, and the slot size that keeps their words on lines of their own.
 */
#ifndef VTOLFLOCK_FUTEX_HELPERS_H
#define VTOLFLOCK_FUTEX_HELPERS_H

#include <linux/futex.h>
#include <stdatomic.h>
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

#endif
