// The line protocol: parse one received line into a command or an error reason.
#ifndef ROVERD_PROTOCOL_H
#define ROVERD_PROTOCOL_H

#include <stdint.h>

enum CommandKind : uint8_t {
    CMD_DRIVE,   // D<left>,<right>
    CMD_STOP,    // S
    CMD_VERSION, // ?
#ifdef ROVERD_FAULT_HOOKS
    CMD_HANG,    // H (fault-injection builds only): spin forever to trip the hardware watchdog
#endif
    CMD_ERROR    // reason holds syntax / range / cmd
};

struct Command {
    CommandKind kind;
    int16_t left;
    int16_t right;
    const char *reason;
};

// `text` holds `length` bytes without the newline; length >= 1.
Command parse_line(const char *text, uint8_t length);

#endif
