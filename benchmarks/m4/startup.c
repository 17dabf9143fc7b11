/* Start-up of the benchmark firmware on the Cortex-M4F of the MPS2 AN386 board: the vector
 * table (initial stack pointer and reset handler first, every fault into one loop), the copy of
 * .data from its load address, the zeroing of .bss, the FPU enabled (CPACR: full access to
 * CP10 and CP11) before any floating-point instruction, then main; main's value ends the run
 * through semihosting (SYS_EXIT), which stops the emulator with that status. */
#include <stdint.h>

#include "semihosting.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void reset_handler(void);
void fault_handler(void);

void fault_handler(void) {
    semihosting_write0("fault\n");
    semihosting_exit(2);
}

__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(uintptr_t)&_estack, /* initial main stack pointer */
    reset_handler,
    fault_handler, /* NMI */
    fault_handler, /* HardFault */
    fault_handler, /* MemManage */
    fault_handler, /* BusFault */
    fault_handler, /* UsageFault */
    0, 0, 0, 0,
    fault_handler, /* SVCall */
    fault_handler, /* DebugMonitor */
    0,
    fault_handler, /* PendSV */
    fault_handler, /* SysTick (its interrupt stays disabled) */
};

#define CPACR (*(volatile uint32_t *)0xE000ED88u)

void reset_handler(void) {
    const uint32_t *src = &_sidata;
    uint32_t *dst;
    for (dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    CPACR |= 0xFu << 20;
    __asm volatile("dsb\n\tisb" ::: "memory");
    semihosting_exit(main());
}
