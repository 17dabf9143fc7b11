/* ARM semihosting on M-profile: the operation in r0, its argument in r1, BKPT 0xAB; the host
 * (the emulator with -semihosting-config enable=on) performs it and returns in r0. */
#include "semihosting.h"

#define SYS_WRITE0 0x04
#define SYS_EXIT 0x18
#define ADP_STOPPED_APPLICATION_EXIT 0x20026
#define ADP_STOPPED_RUNTIME_ERROR 0x20023

static int semihosting_call(int op, const void *arg) {
    register int r0 __asm("r0") = op;
    register const void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void semihosting_write0(const char *text) { (void)semihosting_call(SYS_WRITE0, text); }

void semihosting_exit(int status) {
    int reason = status == 0 ? ADP_STOPPED_APPLICATION_EXIT : ADP_STOPPED_RUNTIME_ERROR;
    (void)semihosting_call(SYS_EXIT, (const void *)reason);
    for (;;) {
    }
}
