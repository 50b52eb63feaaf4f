/*
 * ring_handoff: what one hand-off costs among P processes on one CPU, by how they wait.
 *
 * P processes, all pinned to one CPU, pass a token round a ring: each waits for the word of
 * its own slot in one shared mapping to change, then bumps the next slot's word. Waiting is
 * either FUTEX_WAIT (the passer then FUTEX_WAKEs the next) or a look at the word with
 * sched_yield() between looks; the class is SCHED_OTHER or SCHED_FIFO priority 10 (root or
 * CAP_SYS_NICE). Under SCHED_FIFO a yield puts the caller at the tail of its priority's run
 * queue, so a ring of yielding processes runs round in order without any wake-up.
 *
 * Used by docs/performance-log.md ("The wake-up is not where the turn goes"). Not part of the
 * build: cc -O2 -o ring_handoff docs/experiments/ring_handoff.c
 *
 *   ring_handoff MODE P ROUNDS [CPU]     MODE: futex | futex-fifo | yield | yield-fifo
 *
 * Prints the mean wall time per hand-off, µs: from the first member's receipt of token
 * ROUNDS/10 (the rounds before warm the caches up) to the last member's last pass, ÷ the
 * hand-offs between, (ROUNDS − ROUNDS/10) × P. Forks and exits are not in it.
 */
/* First: it defines _GNU_SOURCE, which the system headers must see. */
#include "futex_helpers.h"

#include <errno.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s futex|futex-fifo|yield|yield-fifo P ROUNDS [CPU]\n", argv[0]);
        return 2;
    }
    const char *mode = argv[1];
    int use_futex = strncmp(mode, "futex", 5) == 0;
    int fifo = strstr(mode, "-fifo") != NULL;
    if (!use_futex && strncmp(mode, "yield", 5) != 0) {
        fprintf(stderr, "unknown mode %s\n", mode);
        return 2;
    }
    int procs = atoi(argv[2]);
    long rounds = atol(argv[3]);
    int cpu = argc > 4 ? atoi(argv[4]) : 0;
    if (procs < 2 || rounds < 1) {
        fprintf(stderr, "need P >= 2 and ROUNDS >= 1\n");
        return 2;
    }
    /* The members' slots, then one for the parent: members ready, and the end stamp. */
    _Atomic unsigned *slots = map_slots((size_t)(procs + 1));
    if (slots == NULL) {
        return 1;
    }
    if (pin_to(cpu) != 0) {
        return 1;
    }
    if (fifo) {
        struct sched_param p = {.sched_priority = 10};
        if (sched_setscheduler(0, SCHED_FIFO, &p) != 0) {
            perror("sched_setscheduler(SCHED_FIFO)");
            return 1;
        }
    }
    _Atomic unsigned *ready = &slots[procs * SLOT_WORDS];
    _Atomic long long *end_ns = (_Atomic long long *)&slots[procs * SLOT_WORDS + 2];
    _Atomic long long *start_ns = (_Atomic long long *)&slots[procs * SLOT_WORDS + 4];
    long warmup = rounds / 10;
    for (int i = 0; i < procs; i++) {
        pid_t pid = fork();
        if (pid < 0) {
            perror("fork");
            return 1;
        }
        if (pid > 0) {
            continue;
        }
        _Atomic unsigned *mine = &slots[i * SLOT_WORDS];
        _Atomic unsigned *next = &slots[((i + 1) % procs) * SLOT_WORDS];
        unsigned seen = 0;
        atomic_fetch_add(ready, 1);
        for (long r = 0; r < rounds; r++) {
            unsigned w;
            while ((w = atomic_load(mine)) == seen) {
                if (use_futex) {
                    futex_wait(mine, seen);
                } else {
                    sched_yield();
                }
            }
            seen = w;
            if (i == 0 && r == warmup) {
                atomic_store(start_ns, now_ns());
            }
            atomic_fetch_add(next, 1);
            if (use_futex) {
                futex_wake(next, 1);
            }
        }
        if (i == procs - 1) {
            atomic_store(end_ns, now_ns());
        }
        _exit(0);
    }
    /* The first token once all are in; the parent then only waits (it is not one of the ring). */
    while (atomic_load(ready) < (unsigned)procs) {
        usleep(1000);
    }
    atomic_fetch_add(&slots[0], 1);
    if (use_futex) {
        futex_wake(&slots[0], 1);
    }
    int status, failed = 0;
    while (wait(&status) > 0) {
        failed |= !WIFEXITED(status) || WEXITSTATUS(status) != 0;
    }
    if (errno != ECHILD || failed) {
        fprintf(stderr, "a ring member failed\n");
        return 1;
    }
    double span_us = (double)(atomic_load(end_ns) - atomic_load(start_ns)) / 1000.0;
    double per = span_us / ((double)(rounds - warmup) * procs);
    printf("%s P=%d: %.2f us per hand-off\n", mode, procs, per);
    return 0;
}
