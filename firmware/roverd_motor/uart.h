// Interrupt-driven USART0 with bounded rings; the receive interrupt handles the `!` stop byte.
#ifndef ROVERD_UART_H
#define ROVERD_UART_H

#include <stdint.h>

#define UART_ESTOP (-2)   // uart_read(): an emergency stop byte arrived here in the stream
#define UART_OVERRUN (-3) // uart_read(): bytes were lost here because the receive ring was full

void uart_begin(uint32_t baud);

// The next received byte (0..255), UART_ESTOP, UART_OVERRUN, or -1 when nothing is waiting.
int16_t uart_read(void);

// True while a `!` was received and uart_read() has not yet returned UART_ESTOP for it.
bool uart_estop_pending(void);

// Queue bytes for sending; waits (interrupts enabled) while the transmit ring is full.
void uart_write(uint8_t byte);
void uart_print(const char *text);
void uart_println(const char *text);

#endif
