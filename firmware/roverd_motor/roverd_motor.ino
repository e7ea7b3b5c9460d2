// roverd motor firmware: drives the two tracks of a Rover 5 from line commands at 115200 baud.
//
//   D<left>,<right>  speeds -255..255    -> ok
//   S                stop                -> ok
//   ?                version             -> roverd-motor <version>
//   anything else                        -> err syntax | err range | err cmd | err overflow
//   !                (one byte, anywhere) stop at once -> estop
// Unsolicited lines: `boot` after a reset, `stop` when the link watchdog stopped the motors.
// Safety: no valid line for 500 ms while moving -> motors zero; the hardware watchdog resets a
// hung board; motors are zero from reset until the host drives them.
#include <avr/wdt.h>

#include "motors.h"
#include "protocol.h"
#include "roverd_motor.h"
#include "uart.h"

// A watchdog reset leaves the watchdog running at its shortest period; turn it off before
// the C runtime and the Arduino init() run, or the board would reset in a loop.
uint8_t reset_cause __attribute__((section(".noinit")));
extern "C" void early_watchdog_off(void) __attribute__((naked, used, section(".init3")));
extern "C" void early_watchdog_off(void) {
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

static char line[ROVERD_LINE_MAX];
static uint8_t line_length;
static bool line_overflow;
static uint32_t last_valid_us;

static void line_reset(void) {
    line_length = 0;
    line_overflow = false;
}

static void handle_line(void) {
    Command command = parse_line(line, line_length);
    switch (command.kind) {
    case CMD_DRIVE:
        last_valid_us = micros();
        if (motors_set(command.left, command.right)) {
            uart_println("ok");
        }
        break;
    case CMD_STOP:
        last_valid_us = micros();
        if (motors_set(0, 0)) {
            uart_println("ok");
        }
        break;
    case CMD_VERSION:
        last_valid_us = micros();
        uart_println("roverd-motor " ROVERD_MOTOR_VERSION);
        break;
#ifdef ROVERD_FAULT_HOOKS
    case CMD_HANG:
        for (;;) {
        }
#endif
    case CMD_ERROR:
        uart_print("err ");
        uart_println(command.reason);
        break;
    }
}

static void receive(int16_t byte) {
    if (byte == UART_ESTOP) {
        line_reset();
        uart_println("estop");
        return;
    }
    if (byte == UART_OVERRUN) {
        line_overflow = true; // the line lost bytes: drop it whole
        return;
    }
    if (byte == '\r') {
        return;
    }
    if (byte == '\n') {
        if (line_overflow) {
            uart_println("err overflow");
        } else if (line_length > 0) {
            handle_line();
        }
        line_reset();
        return;
    }
    if (line_overflow) {
        return;
    }
    if (line_length == ROVERD_LINE_MAX) {
        line_overflow = true;
        return;
    }
    line[line_length++] = (char)byte;
}

void setup(void) {
    motors_begin();
    uart_begin(ROVERD_BAUD);
    wdt_enable(WDTO_250MS);
    last_valid_us = micros();
    uart_println("boot");
}

void loop(void) {
    wdt_reset();
    int16_t byte;
    // Bounded batch so the watchdog checks below run at least every 16 bytes.
    for (uint8_t n = 0; n < 16 && (byte = uart_read()) != -1; ++n) {
        receive(byte);
    }
    if (motors_moving() && micros() - last_valid_us >= ROVERD_LINK_TIMEOUT_US) {
        motors_set(0, 0);
        uart_println("stop");
    }
}
