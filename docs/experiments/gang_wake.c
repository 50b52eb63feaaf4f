/*
 * gang_wake: what waking P processes on one CPU costs per process and turn, by who wakes whom.
 *
 * A leader (the parent, "the world") hands P members a turn and waits until every member has
 * answered; all P + 1 processes are pinned to one CPU. The members answer by adding one to a
 * shared count; the one that completes it wakes the leader. How the turn is handed out:
 *
 *   gang   one futex word for all members: the leader bumps it and wakes them with one
 *          FUTEX_WAKE (the pattern of `wake = "gang"`, common/src/gang.rs);
 *   each   a word per member: the leader bumps and wakes each in turn (a broadcast);
 *   chain  a word per member: the leader wakes the first, each member wakes the next after
 *          answering, the last answers the leader (the pattern of `wake = "chain"`).
 *
 * Used by docs/performance-log.md ("Gang wake-ups"). Not part of the build:
 *   cc -O2 -o gang_wake docs/experiments/gang_wake.c
 *
 *   gang_wake MODE P ROUNDS [CPU]     MODE: gang | each | chain
 *
 * Prints the mean wall time per member per turn, µs, over the rounds after the first tenth
 * (which warm the caches up); forks and exits are not in it.
 */
/* First: it defines _GNU_SOURCE, which the system headers must see. */
#include "futex_helpers.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>

/* Waits until *w differs from *seen and takes the new value. */
static void await_change(_Atomic unsigned *w, unsigned *seen) {
    unsigned v;
    while ((v = atomic_load(w)) == *seen) {
        futex_wait(w, *seen);
    }
    *seen = v;
}

enum mode { GANG, EACH, CHAIN };

int main(int argc, char **argv) {
    if (argc < 4) {
        fprintf(stderr, "usage: %s gang|each|chain P ROUNDS [CPU]\n", argv[0]);
        return 2;
    }
    enum mode mode;
    if (strcmp(argv[1], "gang") == 0) {
        mode = GANG;
    } else if (strcmp(argv[1], "each") == 0) {
        mode = EACH;
    } else if (strcmp(argv[1], "chain") == 0) {
        mode = CHAIN;
    } else {
        fprintf(stderr, "unknown mode %s (gang, each or chain)\n", argv[1]);
        return 2;
    }
    int procs = atoi(argv[2]);
    long rounds = atol(argv[3]);
    int cpu = argc > 4 ? atoi(argv[4]) : 0;
    if (procs < 1 || rounds < 10) {
        fprintf(stderr, "need P >= 1 and ROUNDS >= 10\n");
        return 2;
    }
    /* Slots: one per member, then the gang word, the leader's word, the count. */
    _Atomic unsigned *slots = map_slots((size_t)(procs + 3));
    if (slots == NULL) {
        return 1;
    }
#define SLOT(i) (&slots[(size_t)(i) * SLOT_WORDS])
    _Atomic unsigned *gang = SLOT(procs), *leader = SLOT(procs + 1), *count = SLOT(procs + 2);
    if (pin_to(cpu) != 0) {
        return 1;
    }
    for (int i = 0; i < procs; i++) {
        pid_t pid = fork();
        if (pid < 0) {
            perror("fork");
            return 1;
        }
        if (pid > 0) {
            continue;
        }
        _Atomic unsigned *mine = mode == GANG ? gang : SLOT(i);
        unsigned seen = 0;
        for (long r = 0; r < rounds; r++) {
            await_change(mine, &seen);
            if (mode == CHAIN && i + 1 < procs) {
                atomic_fetch_add(SLOT(i + 1), 1);
                futex_wake(SLOT(i + 1), 1);
            } else if (mode != CHAIN) {
                if (atomic_fetch_add(count, 1) + 1 < (unsigned)procs) {
                    continue;
                }
                atomic_store(count, 0);
            }
            if (mode != CHAIN || i + 1 == procs) {
                atomic_fetch_add(leader, 1);
                futex_wake(leader, 1);
            }
        }
        _exit(0);
    }
    /* Let every member reach its first wait. */
    usleep(100000);
    long warmup = rounds / 10;
    long long t0 = 0;
    unsigned answered = 0;
    for (long r = 0; r < rounds; r++) {
        if (r == warmup) {
            t0 = now_ns();
        }
        switch (mode) {
        case GANG:
            atomic_fetch_add(gang, 1);
            futex_wake(gang, procs);
            break;
        case EACH:
            for (int i = 0; i < procs; i++) {
                atomic_fetch_add(SLOT(i), 1);
                futex_wake(SLOT(i), 1);
            }
            break;
        case CHAIN:
            atomic_fetch_add(SLOT(0), 1);
            futex_wake(SLOT(0), 1);
            break;
        }
        await_change(leader, &answered);
    }
    long long t1 = now_ns();
    int status, failed = 0;
    while (wait(&status) > 0) {
        failed |= !WIFEXITED(status) || WEXITSTATUS(status) != 0;
    }
    if (errno != ECHILD || failed) {
        fprintf(stderr, "a member failed\n");
        return 1;
    }
    double per = (double)(t1 - t0) / 1000.0 / ((double)(rounds - warmup) * procs);
    printf("%s P=%d: %.2f us per member per turn\n", argv[1], procs, per);
    return 0;
}
