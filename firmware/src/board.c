#include "board.h"

#include "config.h"
#include "protocol.h"
#include "servo.h"
#include "settings.h"
#include "uart.h"

#define REPLY_ROOM (2 * (MAX_LINE + 1)) /* a command's answer can be two lines (A and S) */

static settings_t settings;
static bool gripper_open;
static bool failsafe;
static uint32_t last_heartbeat_ms;
static uint32_t next_status_ms;
static uint16_t seq;
static line_rx_t rx;

/* A C or F command waiting for its EEPROM write; no other line is read meanwhile, so that
 * answers stay in order. */
static struct {
    bool active;
    uint16_t id;
    char type;
    settings_t value;
} store;

static void send_status(uint32_t now_ms)
{
    line_begin('S');
    line_str(gripper_open ? "O" : "C");
    line_str(failsafe ? "1" : "0");
    line_int(settings.failsafe_ms);
    if (line_send())
        next_status_ms = now_ms + STATUS_PERIOD_MS; /* an on-change line restarts the period */
}

static void send_id_reply(char type, uint16_t id, const char *what)
{
    line_begin(type);
    line_int(id);
    line_str(what);
    line_send();
}

static void set_gripper(bool open)
{
    gripper_open = open;
    servo_set_open(open);
}

void board_start(char cause, uint32_t now_ms)
{
    settings_load(&settings);
    set_gripper(false);
    failsafe = true; /* no heartbeat seen yet */
    line_rx_init(&rx);
    line_begin('B');
    line_int(PROTOCOL_VERSION);
    char c[2] = {cause, '\0'};
    line_str(c);
    line_send();
    send_status(now_ms);
}

void board_sample(int32_t raw)
{
    /* the 64-bit product needs no rounding care: C's division truncates toward zero */
    int64_t mn = (int64_t)(raw - settings.offset) * settings.scale_nn / 1000000;
    if (mn > 2147483647LL) mn = 2147483647LL;
    if (mn < -2147483647LL) mn = -2147483647LL;
    line_begin('T');
    line_int(seq);
    line_int((int32_t)mn);
    line_int(raw);
    line_send();
    ++seq; /* counts samples, sent or not: a gap tells the companion one was lost */
}

static void command(const rx_message_t *m, uint32_t now_ms)
{
    uint16_t id = (uint16_t)m->field[0];
    switch (m->type) {
    case 'H':
        last_heartbeat_ms = now_ms;
        if (failsafe) {
            failsafe = false;
            send_status(now_ms);
        }
        break;
    case 'G': {
        bool open = m->field[1] == TOK_OPEN;
        if (open && failsafe) {
            send_id_reply('E', id, "FS");
            break;
        }
        bool changed = open != gripper_open;
        set_gripper(open);
        send_id_reply('A', id, "G");
        if (changed)
            send_status(now_ms);
        break;
    }
    case 'C':
    case 'F':
        store.active = true;
        store.id = id;
        store.type = m->type;
        store.value = settings;
        if (m->type == 'C') {
            store.value.offset = m->field[1];
            store.value.scale_nn = m->field[2];
        } else {
            store.value.failsafe_ms = (uint16_t)m->field[1];
        }
        settings_store_start(&store.value);
        break;
    case 'R':
        line_begin('K');
        line_int(id);
        line_int(settings.offset);
        line_int(settings.scale_nn);
        line_int(settings.failsafe_ms);
        line_send();
        break;
    default: /* a type the board itself sends */
        send_id_reply('E', 0, "UNK");
    }
}

static void finish_store(store_state_t result, uint32_t now_ms)
{
    store.active = false;
    if (result == STORE_FAILED) {
        send_id_reply('E', store.id, "EEP");
        return;
    }
    bool changed = store.value.failsafe_ms != settings.failsafe_ms;
    settings = store.value;
    char t[2] = {store.type, '\0'};
    send_id_reply('A', store.id, t);
    if (changed)
        send_status(now_ms);
}

static void receive(uint32_t now_ms)
{
    uint8_t byte;
    rx_message_t msg = {0};
    while (!store.active && uart_tx_room() >= REPLY_ROOM && uart_read(&byte)) {
        switch (line_rx_feed(&rx, byte, &msg)) {
        case RX_NONE: break;
        case RX_MESSAGE: command(&msg, now_ms); break;
        case RX_CORRUPT: send_id_reply('E', 0, "FMT"); break;
        case RX_CHECKSUM: send_id_reply('E', 0, "CRC"); break;
        case RX_TOO_LONG: send_id_reply('E', 0, "LEN"); break;
        case RX_UNKNOWN: send_id_reply('E', 0, "UNK"); break;
        }
    }
}

void board_poll(uint32_t now_ms)
{
    if (store.active) {
        store_state_t result = settings_store_poll();
        if (result == STORE_DONE || result == STORE_FAILED)
            finish_store(result, now_ms);
    }
    receive(now_ms);
    if (!failsafe && now_ms - last_heartbeat_ms > settings.failsafe_ms) {
        failsafe = true;
        set_gripper(false);
        send_status(now_ms);
    }
    if ((int32_t)(now_ms - next_status_ms) >= 0)
        send_status(now_ms);
}

bool board_busy(void) { return store.active || uart_rx_pending(); }
