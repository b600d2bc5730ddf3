#include "uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "config.h"

/* Sizes are powers of two; the 8-bit indices wrap by themselves for the 256-byte buffer. */
#define RX_SIZE 128
#define TX_SIZE 256

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail; /* ISR writes head, main loop reads tail */
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* main loop writes head, ISR reads tail */

ISR(USART_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_SIZE - 1));
    if (next != rx_tail) { /* when full the byte is lost: the frame fails its checksum */
        rx_buf[rx_head] = byte;
        rx_head = next;
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1);
}

void uart_init(void)
{
    /* double speed: UBRR 16 gives 117647 baud (+2.1 %), the Arduino core's choice */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU / (8 * UART_BAUD)) - 1);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

bool uart_rx_pending(void) { return rx_head != rx_tail; }

bool uart_read(uint8_t *byte)
{
    if (rx_head == rx_tail)
        return false;
    *byte = rx_buf[rx_tail];
    rx_tail = (uint8_t)((rx_tail + 1) & (RX_SIZE - 1));
    return true;
}

uint8_t uart_tx_room(void)
{
    uint8_t used;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { used = (uint8_t)(tx_head - tx_tail); }
    return (uint8_t)(TX_SIZE - 1 - used);
}

bool uart_write(const char *data, uint8_t n)
{
    if (uart_tx_room() < n)
        return false;
    uint8_t head = tx_head;
    for (uint8_t i = 0; i < n; ++i) {
        tx_buf[head] = (uint8_t)data[i];
        head = (uint8_t)(head + 1);
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        tx_head = head;
        UCSR0B |= _BV(UDRIE0);
    }
    return true;
}
