/* The two semihosting calls the benchmark firmware makes (ARM semihosting, BKPT 0xAB). */
#ifndef SEMIHOSTING_H
#define SEMIHOSTING_H

/* SYS_WRITE0: write a NUL-terminated string to the host's console. */
void semihosting_write0(const char *text);
/* SYS_EXIT: end the program; 0 is ADP_Stopped_ApplicationExit, any other value an error. */
void semihosting_exit(int status) __attribute__((noreturn));

#endif
