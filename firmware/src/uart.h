/* UART0 at 115200 8N1 with interrupt-driven ring buffers both ways: nothing here waits. */
#ifndef UAVDROP_UART_H
#define UAVDROP_UART_H

#include <stdbool.h>
#include <stdint.h>

void uart_init(void);
/* Next received byte into *byte; false when none is buffered. */
bool uart_read(uint8_t *byte);
/* Whether a received byte is buffered. */
bool uart_rx_pending(void);
/* Free room in the transmit buffer [bytes]. */
uint8_t uart_tx_room(void);
/* Queue n bytes whole, or nothing (false) when they do not fit: a line is never cut. */
bool uart_write(const char *data, uint8_t n);

#endif
