// USART0 driver: 64-byte receive and transmit rings, `!` handled inside the receive interrupt.
//
// The Arduino Serial class is not used: its receive interrupt cannot act on a byte, and the
// stop byte must zero the motors within one byte time even while the main loop waits on a
// full transmit ring (the grbl approach to real-time commands).
#include <Arduino.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "motors.h"
#include "roverd_motor.h"
#include "uart.h"

#define RX_SIZE 64 // power of two
#define TX_SIZE 64 // power of two

static volatile uint8_t rx_ring[RX_SIZE];
static volatile uint8_t rx_head; // written by the interrupt
static volatile uint8_t rx_tail; // written by the main loop
static volatile bool rx_estop;   // a `!` arrived; the ring was emptied
static volatile bool rx_overrun; // a byte was lost at the end of the ring

static volatile uint8_t tx_ring[TX_SIZE];
static volatile uint8_t tx_head;
static volatile uint8_t tx_tail;

void uart_begin(uint32_t baud) {
    // Double speed mode, same divisor as the Arduino core: 115200 baud -> UBRR 16 (+2.1 %).
    uint16_t ubrr = (uint16_t)((F_CPU / 4 / baud - 1) / 2);
    UCSR0A = _BV(U2X0);
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)ubrr;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); // 8N1
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART_RX_vect) {
    uint8_t byte = UDR0;
    if (byte == ROVERD_ESTOP_BYTE) {
        motors_off_from_isr();
        rx_tail = rx_head; // everything queued before the stop is void
        rx_overrun = false;
        rx_estop = true;
        return;
    }
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_SIZE - 1));
    if (next == rx_tail) {
        rx_overrun = true;
        return;
    }
    rx_ring[rx_head] = byte;
    rx_head = next;
}

int16_t uart_read(void) {
    int16_t result = -1;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (rx_estop) {
            rx_estop = false;
            result = UART_ESTOP;
        } else if (rx_tail != rx_head) {
            result = rx_ring[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) & (RX_SIZE - 1));
        } else if (rx_overrun) {
            rx_overrun = false;
            result = UART_OVERRUN;
        }
    }
    return result;
}

bool uart_estop_pending(void) {
    return rx_estop;
}

ISR(USART_UDRE_vect) {
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_ring[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1) & (TX_SIZE - 1));
}

void uart_write(uint8_t byte) {
    uint8_t next = (uint8_t)((tx_head + 1) & (TX_SIZE - 1));
    while (next == tx_tail) {
        // Ring full: the UDRE interrupt drains it at one byte per 87 us.
    }
    tx_ring[tx_head] = byte;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        tx_head = next;
        UCSR0B |= _BV(UDRIE0);
    }
}

void uart_print(const char *text) {
    while (*text != '\0') {
        uart_write((uint8_t)*text++);
    }
}

void uart_println(const char *text) {
    uart_print(text);
    uart_write('\n');
}
