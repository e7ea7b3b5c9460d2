// Strict parser: `D<int>,<int>` with 1-3 digits and an optional sign, `S`, `?`; nothing else.
#include "protocol.h"
#include "roverd_motor.h"

static Command error(const char *reason) {
    Command command = {CMD_ERROR, 0, 0, reason};
    return command;
}

// Parse a signed decimal at text[*at]; 0 = ok, 1 = syntax, 2 = out of range.
static uint8_t parse_speed(const char *text, uint8_t length, uint8_t *at, int16_t *value) {
    bool negative = false;
    if (*at < length && (text[*at] == '-' || text[*at] == '+')) {
        negative = text[*at] == '-';
        ++*at;
    }
    uint8_t digits = 0;
    uint16_t magnitude = 0;
    while (*at < length && text[*at] >= '0' && text[*at] <= '9') {
        if (magnitude < 1000) {
            magnitude = (uint16_t)(magnitude * 10 + (uint16_t)(text[*at] - '0'));
        }
        ++digits;
        ++*at;
    }
    if (digits == 0) {
        return 1;
    }
    if (digits > 3 || magnitude > ROVERD_SPEED_MAX) {
        return 2;
    }
    *value = negative ? -(int16_t)magnitude : (int16_t)magnitude;
    return 0;
}

Command parse_line(const char *text, uint8_t length) {
    switch (text[0]) {
    case 'D': {
        Command command = {CMD_DRIVE, 0, 0, 0};
        uint8_t at = 1;
        uint8_t left = parse_speed(text, length, &at, &command.left);
        if (left == 1 || at >= length || text[at] != ',') {
            return error("syntax");
        }
        ++at;
        uint8_t right = parse_speed(text, length, &at, &command.right);
        if (right == 1 || at != length) {
            return error("syntax");
        }
        if (left == 2 || right == 2) {
            return error("range");
        }
        return command;
    }
    case 'S':
        if (length != 1) {
            return error("syntax");
        }
        return Command{CMD_STOP, 0, 0, 0};
    case '?':
        if (length != 1) {
            return error("syntax");
        }
        return Command{CMD_VERSION, 0, 0, 0};
#ifdef ROVERD_FAULT_HOOKS
    case 'H':
        return Command{CMD_HANG, 0, 0, 0};
#endif
    default:
        return error("cmd");
    }
}
