#include "protocol.h"

#include <stdlib.h>
#include <string.h>
#include <util/crc16.h>

#include "uart.h"

/* --- receiving ---------------------------------------------------------------------------- */

/* Field kinds: integer ranges (lower case) and token sets (upper case). */
typedef struct {
    char kind;
    int32_t lo, hi;
} int_kind_t;

static const int_kind_t INT_KINDS[] = {
    {'i', 1, 65535},                      /* command id */
    {'q', 0, 65535},                      /* sequence number, error id */
    {'l', -2147483647L, 2147483647L},     /* int32 without INT32_MIN */
    {'z', -2147483647L, 2147483647L},     /* same, non-zero (a calibration slope) */
    {'r', -8388608L, 8388607L},           /* 24-bit HX711 reading */
    {'f', 100, 60000},                    /* fail-safe timeout [ms] */
    {'v', 0, 255},                        /* protocol version */
};

/* Token sets, separated by '|'; a field matches one token whole. */
static const char *token_set(char kind)
{
    switch (kind) {
    case 'G': return "C|O";                          /* gripper: index = TOK_* */
    case 'B': return "0|1";                          /* flag */
    case 'A': return "G|C|F";                        /* acknowledged command type */
    case 'E': return "CRC|FMT|LEN|UNK|FS|EEP";       /* error code */
    case 'C': return "P|E|B|W|U";                    /* boot cause */
    default: return NULL;
    }
}

/* Every type the protocol knows, both directions, with its field kinds: a board-side type
 * sent to the board is parsed (a malformed one is FMT, as in the Python parser) and then
 * refused as UNK by the caller. */
static const char *type_fields(char type)
{
    switch (type) {
    case 'T': return "qlr";
    case 'S': return "GBf";
    case 'A': return "iA";
    case 'E': return "qE";
    case 'K': return "irlf";
    case 'B': return "vC";
    case 'H': return "";
    case 'G': return "iG";
    case 'C': return "irz";
    case 'F': return "if";
    case 'R': return "i";
    default: return NULL;
    }
}

static bool parse_int(const char *s, uint8_t n, char kind, int32_t *out)
{
    const int_kind_t *k = NULL;
    for (uint8_t i = 0; i < sizeof INT_KINDS / sizeof INT_KINDS[0]; ++i)
        if (INT_KINDS[i].kind == kind)
            k = &INT_KINDS[i];
    if (k == NULL)
        return false;
    bool negative = n > 0 && s[0] == '-';
    uint8_t start = negative ? 1 : 0;
    uint8_t digits = (uint8_t)(n - start);
    if (digits < 1 || digits > 10)
        return false;
    int64_t v = 0;
    for (uint8_t i = start; i < n; ++i) {
        if (s[i] < '0' || s[i] > '9')
            return false;
        v = v * 10 + (s[i] - '0');
    }
    if (negative)
        v = -v;
    if (v < k->lo || v > k->hi || (kind == 'z' && v == 0))
        return false;
    *out = (int32_t)v;
    return true;
}

static bool parse_token(const char *s, uint8_t n, const char *set, int32_t *out)
{
    int32_t index = 0;
    for (const char *t = set;; ++index) {
        const char *end = strchr(t, '|');
        uint8_t len = (uint8_t)(end ? (size_t)(end - t) : strlen(t));
        if (len == n && memcmp(t, s, n) == 0) {
            *out = index;
            return true;
        }
        if (end == NULL)
            return false;
        t = end + 1;
    }
}

static uint8_t hex_digit(char c)
{
    if (c >= '0' && c <= '9') return (uint8_t)(c - '0');
    if (c >= 'A' && c <= 'F') return (uint8_t)(c - 'A' + 10);
    if (c >= 'a' && c <= 'f') return (uint8_t)(c - 'a' + 10);
    return 0xFF;
}

/* The checks of parse_frame(): printable bytes, "*CC" at the end, checksum, type, fields. */
static rx_event_t parse_frame(const char *f, uint8_t len, rx_message_t *msg)
{
    for (uint8_t i = 0; i < len; ++i)
        if ((uint8_t)f[i] < 0x20 || (uint8_t)f[i] > 0x7E)
            return RX_CORRUPT;
    if (len < 3 || f[len - 3] != '*')
        return RX_CORRUPT;
    uint8_t hi = hex_digit(f[len - 2]), lo = hex_digit(f[len - 1]);
    if (hi == 0xFF || lo == 0xFF)
        return RX_CORRUPT;
    uint8_t body_len = (uint8_t)(len - 3);
    uint8_t crc = 0;
    for (uint8_t i = 0; i < body_len; ++i)
        crc = _crc8_ccitt_update(crc, (uint8_t)f[i]);
    if (crc != (uint8_t)(hi << 4 | lo))
        return RX_CHECKSUM;

    const char *comma = memchr(f, ',', body_len);
    uint8_t type_len = comma ? (uint8_t)(comma - f) : body_len;
    const char *kinds = type_len == 1 ? type_fields(f[0]) : NULL;
    if (kinds == NULL)
        return RX_UNKNOWN;
    msg->type = f[0];
    uint8_t n_fields = 0, pos = type_len;
    while (pos < body_len) { /* at a ',' */
        uint8_t start = (uint8_t)(pos + 1), end = start;
        while (end < body_len && f[end] != ',')
            ++end;
        char kind = kinds[n_fields];
        if (kind == '\0')
            return RX_CORRUPT; /* too many fields */
        const char *set = token_set(kind);
        int32_t value;
        bool ok = set ? parse_token(f + start, (uint8_t)(end - start), set, &value)
                      : parse_int(f + start, (uint8_t)(end - start), kind, &value);
        if (!ok)
            return RX_CORRUPT;
        msg->field[n_fields++] = value;
        pos = end;
    }
    return kinds[n_fields] == '\0' ? RX_MESSAGE : RX_CORRUPT;
}

void line_rx_init(line_rx_t *rx)
{
    rx->len = 0;
    rx->in_frame = false;
    rx->overlong = false;
}

/* A frame ends: at "\n", or truncated by the next "$". */
static rx_event_t end_frame(line_rx_t *rx, bool truncated, rx_message_t *msg)
{
    rx_event_t ev = RX_NONE;
    if (rx->in_frame) {
        uint8_t len = rx->len;
        if (!truncated && len > 0 && rx->buf[len - 1] == '\r')
            --len;
        if (rx->overlong)
            ev = RX_TOO_LONG;
        else if (truncated)
            ev = RX_CORRUPT;
        else
            ev = len + 1 > MAX_LINE ? RX_TOO_LONG : parse_frame(rx->buf, len, msg);
    }
    line_rx_init(rx);
    return ev;
}

rx_event_t line_rx_feed(line_rx_t *rx, uint8_t byte, rx_message_t *msg)
{
    if (byte == '$') {
        rx_event_t ev = end_frame(rx, true, msg);
        rx->in_frame = true;
        return ev;
    }
    if (byte == '\n')
        return end_frame(rx, false, msg);
    if (rx->in_frame) {
        if (rx->len < MAX_LINE) /* one byte beyond MAX_LINE leaves room for a "\r" */
            rx->buf[rx->len++] = (char)byte;
        else
            rx->overlong = true;
    }
    return RX_NONE; /* bytes outside a frame are garbage: never answered */
}

/* --- sending ------------------------------------------------------------------------------ */

static char out[MAX_LINE + 2];
static uint8_t out_len;

static void append(const char *s)
{
    while (*s && out_len < MAX_LINE - 3)
        out[out_len++] = *s++;
}

void line_begin(char type)
{
    out[0] = '$';
    out[1] = type;
    out_len = 2;
}

void line_int(int32_t value)
{
    char digits[12];
    ltoa(value, digits, 10);
    append(",");
    append(digits);
}

void line_str(const char *text)
{
    append(",");
    append(text);
}

bool line_send(void)
{
    static const char HEX[] = "0123456789ABCDEF";
    uint8_t crc = 0;
    for (uint8_t i = 1; i < out_len; ++i)
        crc = _crc8_ccitt_update(crc, (uint8_t)out[i]);
    out[out_len++] = '*';
    out[out_len++] = HEX[crc >> 4];
    out[out_len++] = HEX[crc & 0x0F];
    out[out_len++] = '\n';
    return uart_write(out, out_len);
}
