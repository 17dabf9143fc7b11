/* Memory map of the MPS2 AN386 board (Cortex-M4F) as the emulator models it: code in the
 * 4 MB SSRAM1 at 0x00000000 (the vector table at its start, where the core reads its initial
 * stack pointer and reset vector), data, stack and heap in SSRAM2/3 at 0x20000000. */
ENTRY(reset_handler)

MEMORY
{
    CODE (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
_stack_size = 64K;

SECTIONS
{
    .text :
    {
        KEEP(*(.isr_vector))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > CODE

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > CODE
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > CODE

    _sidata = LOADADDR(.data);
    .data :
    {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > CODE

    .bss (NOLOAD) :
    {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
        end = .;        /* the C library's heap start (the estimators never allocate) */
    } > RAM

    _stack_limit = _estack - _stack_size;
    ASSERT(_ebss <= _stack_limit, "static data overlaps the stack")
}
