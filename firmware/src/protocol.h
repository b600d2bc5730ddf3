/* The line protocol of docs/arduino-protocol.md: receiving and checking frames, parsing their
 * fields, and formatting lines, with integers only.
 *
 * The receiver mirrors uavdrop/links/arduino_protocol.py's LineParser and parse_frame rule for
 * rule, so that the firmware and the simulated board refuse exactly the same lines. */
#ifndef UAVDROP_PROTOCOL_H
#define UAVDROP_PROTOCOL_H

#include <stdbool.h>
#include <stdint.h>

#define PROTOCOL_VERSION 1
#define MAX_LINE 64   /* longest frame, "$" to the last checksum digit [bytes] */
#define MAX_FIELDS 4

typedef enum {
    RX_NONE,      /* nothing completed (mid-frame, garbage, empty line) */
    RX_MESSAGE,   /* a good frame of a known type: see rx_message_t */
    RX_CORRUPT,   /* truncated, malformed, or a bad field behind a good checksum: E,0,FMT */
    RX_CHECKSUM,  /* checksum mismatch: E,0,CRC */
    RX_TOO_LONG,  /* more than MAX_LINE bytes: E,0,LEN */
    RX_UNKNOWN,   /* good checksum, unknown type: E,0,UNK */
} rx_event_t;

typedef struct {
    char type;                 /* 'H', 'G', 'T', ... */
    int32_t field[MAX_FIELDS]; /* integers; a token field holds its index in the token set */
} rx_message_t;

typedef struct {
    char buf[MAX_LINE];        /* bytes after the "$" */
    uint8_t len;
    bool in_frame;
    bool overlong;
} line_rx_t;

void line_rx_init(line_rx_t *rx);
/* Feed one received byte; on RX_MESSAGE *msg holds the message. */
rx_event_t line_rx_feed(line_rx_t *rx, uint8_t byte, rx_message_t *msg);

/* Token indices for the one-letter and word fields. */
enum { TOK_CLOSED = 0, TOK_OPEN = 1 };  /* G and S gripper field: "C", "O" */

/* Outgoing lines: begin, add fields, end; the line is kept in a static buffer. */
void line_begin(char type);
void line_int(int32_t value);
void line_str(const char *text);
/* Close the line (checksum, newline) and queue it whole; false if the UART had no room. */
bool line_send(void);

#endif
