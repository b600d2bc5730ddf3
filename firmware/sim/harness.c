/* Run the uavdrop firmware in simavr as an Arduino Uno with its load cell and gripper servo.
 *
 *   harness [--eeprom FILE] [--offset COUNTS] [--scale-nn NN] [--outlive LOG] ELF
 *
 * - UART0 is bridged to a pty (its slave path is reported at start): the companion opens it
 *   as it would open /dev/ttyACM0. The harness keeps the slave open itself, so the companion
 *   may close and re-open it.
 * - An HX711 is emulated on PD2 (DOUT), PD3 (SCK) and PD4 (RATE: high 80 Hz, low 10 Hz): it
 *   converts the tension set on stdin into counts with the cell's own calibration
 *   raw = offset + round(tension * 1e9 / scale_nn), saturated to 24 bits, and shifts them
 *   out MSB first on SCK's rising edges; 25 pulses select gain 128, SCK high for more than
 *   60 us powers it down.
 * - The servo pulse on PB1 (OC1A, Arduino D9) is timed from the pin's edges.
 * - Simulated time is paced to the wall clock (when the host falls more than 50 ms behind,
 *   the pacing restarts from now rather than racing to catch up).
 * - EEPROM persists in FILE: loaded at start, saved whenever it changes and at exit.
 *
 * Control, one command a line on stdin, each answered by "ok <command>" on stdout:
 *   tension <N>   the force on the cell [N]
 *   reset         pull the reset pin (MCUSR EXTRF), as the USB adapter's DTR does
 *   hang          stall the firmware (interrupts off, jump-to-self) so the watchdog must act
 *   time          answer "time <simulated seconds>"
 *   stats         answer "stats <key>=<value> ..." (HX711 and bridge counters)
 *   quit          save the EEPROM and exit (as does end of input, unless --outlive)
 * Reports on stdout: "pty <path>" once ready; "servo <width_us> <period_us>" whenever the
 * pulse width changes ("servo 0 0" when the pulses stop); "crashed" if the core crashes.
 * simavr's own messages go to stderr.
 *
 * --outlive LOG: the board outlives the process that started it, as a real board outlives a
 * crashed companion process: end of input no longer quits (SIGTERM or "quit" does). LOG gets
 * "pid <pid>" at start, every report above, "eof" when the input ends and, from then on, the
 * bytes the firmware sends on its UART ("tx <hex>") and "alive <width_us>" once a second; each
 * line begins with the wall time (CLOCK_REALTIME, seconds), the clock other processes share.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_eeprom.h"
#include "avr_extint.h"
#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"

#define FREQUENCY 16000000u
#define SLICE_CYCLES (FREQUENCY / 1000) /* run 1 ms of AVR time between I/O checks */
#define MAX_LAG_NS 50000000LL
#define EEPROM_SIZE 1024
#define HX711_POWER_DOWN_CYCLES (60u * (FREQUENCY / 1000000u))
#define SERVO_TIMEOUT_CYCLES (60u * (FREQUENCY / 1000u)) /* three 50 Hz periods */

static FILE *report;  /* the real stdout; fd 1 is pointed at stderr for simavr's chatter */
static FILE *outlive_log; /* --outlive: the log kept after the input ends, else NULL */
static bool input_open = true;
static avr_t *avr;

static double real_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void log_line(const char *fmt, va_list ap)
{
    if (outlive_log == NULL)
        return;
    fprintf(outlive_log, "%.6f ", real_s());
    vfprintf(outlive_log, fmt, ap);
    fputc('\n', outlive_log);
    fflush(outlive_log);
}

static void note(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    log_line(fmt, ap);
    va_end(ap);
}

static void say(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    if (input_open) { /* nobody reads stdout once the input ended */
        va_list copy;
        va_copy(copy, ap);
        vfprintf(report, fmt, copy);
        va_end(copy);
        fputc('\n', report);
        fflush(report);
    }
    log_line(fmt, ap);
    va_end(ap);
}

static void to_stderr(avr_t *a, const int level, const char *fmt, va_list ap)
{
    (void)a;
    if (level <= LOG_WARNING)
        vfprintf(stderr, fmt, ap);
}

static int64_t wall_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static int64_t cycles_ns(avr_cycle_count_t c) { return (int64_t)(c * 1000ULL / (FREQUENCY / 1000000u)); }

/* --- UART <-> pty --------------------------------------------------------------------------- */

static int pty_master = -1;
static uint8_t to_avr[4096];
static size_t to_avr_len;
static uint8_t from_avr[8192];
static size_t from_avr_len;
static bool uart_xoff;
static avr_irq_t *uart_in;
static unsigned long tx_dropped;

static void feed_uart(void)
{
    size_t sent = 0;
    while (!uart_xoff && sent < to_avr_len)
        avr_raise_irq(uart_in, to_avr[sent++]); /* may raise XOFF re-entrantly */
    memmove(to_avr, to_avr + sent, to_avr_len - sent);
    to_avr_len -= sent;
}

static void on_uart_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    uart_xoff = false;
    feed_uart();
}

static void on_uart_xoff(struct avr_irq_t *irq, uint32_t value, void *param) { uart_xoff = true; }

static char tx_hex[2 * 128 + 1]; /* --outlive: the firmware's current line, in hex */
static size_t tx_hex_len;

static void log_tx(uint8_t byte)
{
    static const char digits[] = "0123456789abcdef";
    tx_hex[tx_hex_len++] = digits[byte >> 4];
    tx_hex[tx_hex_len++] = digits[byte & 15];
    if (byte == '\n' || tx_hex_len == sizeof tx_hex - 1) {
        tx_hex[tx_hex_len] = '\0';
        note("tx %s", tx_hex);
        tx_hex_len = 0;
    }
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    if (outlive_log != NULL && !input_open)
        log_tx((uint8_t)value);
    if (from_avr_len < sizeof from_avr)
        from_avr[from_avr_len++] = (uint8_t)value;
    else
        ++tx_dropped;
}

static void open_pty(void)
{
    int slave;
    char name[256];
    if (openpty(&pty_master, &slave, name, NULL, NULL) < 0) {
        perror("openpty");
        exit(1);
    }
    struct termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio); /* no echo or line editing before the companion configures the port */
    tcsetattr(slave, TCSANOW, &tio);
    /* the slave stays open (never read here): the master then sees no hang-up when the
     * companion closes its end, and the companion can re-open the same path */
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    say("pty %s", name);
}

static void pump_pty(bool readable)
{
    if (readable && to_avr_len < sizeof to_avr) {
        ssize_t n = read(pty_master, to_avr + to_avr_len, sizeof to_avr - to_avr_len);
        if (n > 0) {
            to_avr_len += (size_t)n;
            feed_uart();
        }
    }
    if (from_avr_len > 0) {
        ssize_t n = write(pty_master, from_avr, from_avr_len);
        if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            tx_dropped += from_avr_len; /* nobody reads: a USB adapter without a host drops */
            from_avr_len = 0;
        } else if (n > 0) {
            memmove(from_avr, from_avr + n, from_avr_len - (size_t)n);
            from_avr_len -= (size_t)n;
        }
    }
}

/* --- HX711 ---------------------------------------------------------------------------------- */

enum { HX_DOUT = 2, HX_SCK = 3, HX_RATE = 4 };

static struct {
    double tension_n;
    int32_t offset, scale_nn;   /* the cell's true calibration */
    int32_t data;               /* latched conversion */
    bool ready;                 /* DOUT low, data waiting */
    bool reading;
    bool powered_down;
    bool sck_high;
    int pulses;
    avr_cycle_count_t next_conversion, sck_rise;
    unsigned long conversions, reads, wrong_gain, overwritten, powerdowns;
    avr_irq_t *dout;
} hx;

static void hx_set_dout(int level)
{
    avr_ioport_external_t ext = {.name = 'D', .mask = 1 << HX_DOUT, .value = level << HX_DOUT};
    avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &ext); /* stronger than the pull-up */
    avr_raise_irq(hx.dout, level);
}

static int32_t hx_counts(void)
{
    double raw = hx.offset + llround(hx.tension_n * 1e9 / hx.scale_nn);
    if (raw > 8388607.0) raw = 8388607.0;
    if (raw < -8388608.0) raw = -8388608.0;
    return (int32_t)raw;
}

static bool rate_pin_high(void)
{
    avr_ioport_state_t st;
    avr_ioctl(avr, AVR_IOCTL_IOPORT_GETSTATE('D'), &st);
    return (st.ddr & st.port & (1 << HX_RATE)) != 0;
}

static void hx_finish_read(void)
{
    if (!hx.reading)
        return;
    hx.reading = false;
    ++hx.reads;
    if (hx.pulses != 25)
        ++hx.wrong_gain;
}

/* Called between instructions: a conversion completes every 1/80 s (or 1/10 s). */
static void hx_tick(void)
{
    if (avr->cycle < hx.next_conversion)
        return;
    hx.next_conversion += FREQUENCY / (rate_pin_high() ? 80u : 10u);
    if (hx.powered_down)
        return;
    hx_finish_read();
    ++hx.conversions;
    if (hx.ready)
        ++hx.overwritten; /* the firmware did not read the previous one in time */
    hx.data = hx_counts();
    hx.ready = true;
    hx.pulses = 0;
    hx_set_dout(0);
}

static void on_sck(struct avr_irq_t *irq, uint32_t value, void *param)
{
    if (value) {
        hx.sck_rise = avr->cycle;
        hx.sck_high = true;
        if (hx.powered_down || !(hx.ready || hx.reading))
            return;
        hx.ready = false;
        hx.reading = true;
        ++hx.pulses;
        hx_set_dout(hx.pulses <= 24 ? (hx.data >> (24 - hx.pulses)) & 1 : 1);
        return;
    }
    if (!hx.sck_high)
        return; /* the pin's first level at start or after a reset */
    hx.sck_high = false;
    if (avr->cycle - hx.sck_rise > HX711_POWER_DOWN_CYCLES && !hx.powered_down) {
        ++hx.powerdowns;
        hx.powered_down = true;
        hx.reading = hx.ready = false;
        hx_set_dout(1);
    } else if (hx.powered_down) {
        hx.powered_down = false; /* wakes on SCK low; the first conversion comes one period on */
        hx.next_conversion = avr->cycle + FREQUENCY / (rate_pin_high() ? 80u : 10u);
    }
}

/* --- servo ---------------------------------------------------------------------------------- */

static struct {
    avr_cycle_count_t rise;
    bool seen_rise;
    long width_us, period_us;   /* last reported */
    long new_period_us;
} servo;

static long us_rounded(avr_cycle_count_t cycles)
{
    return (long)((cycles + FREQUENCY / 2000000u) / (FREQUENCY / 1000000u));
}

/* simavr 1.6 keeps a fast-PWM timer's compare time when OCR1A is written, where the chip
 * loads the new value at the next BOTTOM (OCR1A is double-buffered). The harness does what
 * the chip does: one cycle after that BOTTOM it has simavr re-arm Timer1 from TCCR1B (clock
 * off, clock on), so the pulse after BOTTOM has the new width. */
#define REG_TCCR1B 0x81
#define REG_OCR1AL 0x88
#define TCCR1B_CS_MASK 0x07

static bool ocr1a_written;

static void on_ocr1a_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param)
{
    ocr1a_written = true;
}

static avr_cycle_count_t rearm_timer1(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    int io = AVR_DATA_TO_IO(REG_TCCR1B);
    uint8_t tccr1b = a->data[REG_TCCR1B];
    a->io[io].w.c(a, REG_TCCR1B, tccr1b & ~TCCR1B_CS_MASK, a->io[io].w.param);
    a->io[io].w.c(a, REG_TCCR1B, tccr1b, a->io[io].w.param);
    return 0;
}

static void on_servo_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    if (value && ocr1a_written) {
        ocr1a_written = false;
        avr_cycle_timer_register(avr, 1, rearm_timer1, NULL);
    }
    if (value) {
        if (servo.seen_rise)
            servo.new_period_us = us_rounded(avr->cycle - servo.rise);
        servo.rise = avr->cycle;
        servo.seen_rise = true;
        return;
    }
    if (!servo.seen_rise)
        return;
    long width = us_rounded(avr->cycle - servo.rise);
    if (labs(width - servo.width_us) > 2 || (servo.new_period_us && servo.period_us == 0)) {
        servo.width_us = width;
        servo.period_us = servo.new_period_us;
        say("servo %ld %ld", servo.width_us, servo.period_us);
    }
}

static void servo_check_stopped(void)
{
    if (servo.width_us != 0 && avr->cycle - servo.rise > SERVO_TIMEOUT_CYCLES) {
        servo.width_us = servo.period_us = servo.new_period_us = 0;
        servo.seen_rise = false;
        say("servo 0 0");
    }
}

/* --- EEPROM file ---------------------------------------------------------------------------- */

static const char *eeprom_path;
static uint8_t eeprom_saved[EEPROM_SIZE];

static void eeprom_io(uint32_t ctl, uint8_t *buf)
{
    avr_eeprom_desc_t d = {.ee = buf, .offset = 0, .size = EEPROM_SIZE};
    avr_ioctl(avr, ctl, &d);
    if (ctl == AVR_IOCTL_EEPROM_GET && d.ee != buf)
        memcpy(buf, d.ee, EEPROM_SIZE); /* GET may point d.ee at simavr's own copy */
}

static void eeprom_load(void)
{
    FILE *f = eeprom_path ? fopen(eeprom_path, "rb") : NULL;
    if (f != NULL) {
        uint8_t buf[EEPROM_SIZE];
        if (fread(buf, 1, sizeof buf, f) == sizeof buf)
            eeprom_io(AVR_IOCTL_EEPROM_SET, buf);
        fclose(f);
    }
    eeprom_io(AVR_IOCTL_EEPROM_GET, eeprom_saved);
}

static void eeprom_save_if_changed(void)
{
    uint8_t now[EEPROM_SIZE];
    eeprom_io(AVR_IOCTL_EEPROM_GET, now);
    if (eeprom_path == NULL || memcmp(now, eeprom_saved, sizeof now) == 0)
        return;
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp", eeprom_path);
    FILE *f = fopen(tmp, "wb");
    if (f == NULL || fwrite(now, 1, sizeof now, f) != sizeof now || fclose(f) != 0) {
        perror(tmp);
        return;
    }
    if (rename(tmp, eeprom_path) == 0)
        memcpy(eeprom_saved, now, sizeof now);
}

/* --- control -------------------------------------------------------------------------------- */

static uint32_t hang_addr;
static bool quit;

static void command(char *line)
{
    char *arg = strchr(line, ' ');
    if (arg)
        *arg++ = '\0';
    if (strcmp(line, "tension") == 0 && arg) {
        hx.tension_n = strtod(arg, NULL);
    } else if (strcmp(line, "reset") == 0) {
        avr_reset(avr);
        avr->state = cpu_Running; /* a core reset while asleep would stay asleep */
        avr_regbit_set(avr, avr->reset_flags.extrf);
    } else if (strcmp(line, "hang") == 0) {
        avr->pc = hang_addr; /* _exit: cli, then a jump to itself */
        avr->state = cpu_Running;
    } else if (strcmp(line, "time") == 0) {
        say("time %.6f", (double)avr->cycle / FREQUENCY);
    } else if (strcmp(line, "stats") == 0) {
        say("stats conversions=%lu reads=%lu wrong_gain=%lu overwritten=%lu powerdowns=%lu "
            "tx_dropped=%lu",
            hx.conversions, hx.reads, hx.wrong_gain, hx.overwritten, hx.powerdowns, tx_dropped);
    } else if (strcmp(line, "quit") == 0) {
        quit = true;
    } else {
        say("error unknown command %s", line);
        return;
    }
    say("ok %s", line);
}

static char control[1024];
static size_t control_len;

static void read_control(void)
{
    ssize_t n = read(0, control + control_len, sizeof control - 1 - control_len);
    if (n <= 0) { /* the controlling process went away */
        input_open = false;
        if (outlive_log == NULL)
            quit = true;
        else
            note("eof");
        return;
    }
    control_len += (size_t)n;
    char *nl;
    while ((nl = memchr(control, '\n', control_len)) != NULL) {
        *nl = '\0';
        command(control);
        size_t used = (size_t)(nl + 1 - control);
        memmove(control, nl + 1, control_len - used);
        control_len -= used;
    }
    if (control_len == sizeof control - 1)
        control_len = 0; /* an over-long line: drop it */
}

/* --- main ----------------------------------------------------------------------------------- */

static void no_sleep(avr_t *a, avr_cycle_count_t how_long) { (void)a; (void)how_long; }

static void on_signal(int sig) { (void)sig; quit = true; }

static uint32_t find_symbol(elf_firmware_t *fw, const char *name)
{
    for (uint32_t i = 0; i < fw->symbolcount; ++i)
        if (strcmp(fw->symbol[i]->symbol, name) == 0)
            return fw->symbol[i]->addr;
    fprintf(stderr, "harness: symbol %s not found in the ELF\n", name);
    exit(1);
}

static void usage(void)
{
    fprintf(stderr, "usage: harness [--eeprom FILE] [--offset COUNTS] [--scale-nn NN] "
                    "[--outlive LOG] ELF\n");
    exit(2);
}

int main(int argc, char **argv)
{
    report = fdopen(dup(1), "w");
    dup2(2, 1);
    avr_global_logger_set(to_stderr);
    hx.offset = 8000;
    hx.scale_nn = 25000;
    const char *elf = NULL;
    for (int i = 1; i < argc; ++i) {
        if (strcmp(argv[i], "--eeprom") == 0 && i + 1 < argc)
            eeprom_path = argv[++i];
        else if (strcmp(argv[i], "--offset") == 0 && i + 1 < argc)
            hx.offset = (int32_t)strtol(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "--scale-nn") == 0 && i + 1 < argc)
            hx.scale_nn = (int32_t)strtol(argv[++i], NULL, 10);
        else if (strcmp(argv[i], "--outlive") == 0 && i + 1 < argc) {
            outlive_log = fopen(argv[++i], "a");
            if (outlive_log == NULL) {
                perror(argv[i]);
                return 1;
            }
        } else if (argv[i][0] != '-' && elf == NULL)
            elf = argv[i];
        else
            usage();
    }
    if (elf == NULL || hx.scale_nn == 0)
        usage();

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "harness: cannot read %s\n", elf);
        return 1;
    }
    strcpy(fw.mmcu, "atmega328p");
    fw.frequency = FREQUENCY;
    avr = avr_make_mcu_by_name("atmega328p");
    if (avr == NULL)
        return 1;
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->sleep = no_sleep; /* pacing is done here, not by simavr's usleep */
    for (uint8_t i = 0; i < 2; ++i) /* INT0/INT1 share PD2/PD3 with the HX711 and are unused: */
        avr_extint_set_strict_lvl_trig(avr, i, 0); /* no level polling every cycle */
    hang_addr = find_symbol(&fw, "_exit");
    eeprom_load();

    uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO; /* binary bytes, not lines for simavr's console */
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            on_uart_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            on_uart_xon, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
                            on_uart_xoff, NULL);
    hx.dout = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), HX_DOUT);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('D'), HX_SCK), on_sck,
                            NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 1), on_servo_pin,
                            NULL);
    avr_register_io_write(avr, REG_OCR1AL, on_ocr1a_write, NULL);
    hx_set_dout(1);
    hx.next_conversion = FREQUENCY / 80u;

    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);
    note("pid %ld", (long)getpid());
    open_pty();

    int64_t wall0 = wall_ns();
    avr_cycle_count_t cycle0 = avr->cycle;
    int64_t last_save = wall0;
    int64_t last_alive = wall0;
    while (!quit) {
        avr_cycle_count_t end = avr->cycle + SLICE_CYCLES;
        avr->run_cycle_limit = SLICE_CYCLES; /* else sleep advances one cycle a step (and
                                                every reset sets it back to 1) */
        while (avr->cycle < end) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed) {
                fprintf(stderr, "harness: core stopped (state %d) at pc 0x%x\n", state, avr->pc);
                say("crashed");
                eeprom_save_if_changed();
                return 1;
            }
            hx_tick();
        }
        servo_check_stopped();

        int64_t ahead = cycles_ns(avr->cycle - cycle0) - (wall_ns() - wall0);
        if (ahead < -MAX_LAG_NS) { /* the host stalled: pace from now on */
            wall0 = wall_ns();
            cycle0 = avr->cycle;
            ahead = 0;
        }
        struct pollfd fds[2] = {
            {.fd = input_open ? 0 : -1, .events = POLLIN}, /* -1: not polled */
            {.fd = pty_master, .events = POLLIN | (from_avr_len ? POLLOUT : 0)},
        };
        if (ahead > 999999999LL)
            ahead = 999999999LL;
        struct timespec timeout = {.tv_sec = 0, .tv_nsec = ahead > 0 ? ahead : 0};
        if (ppoll(fds, 2, &timeout, NULL) > 0) {
            if (fds[0].revents & (POLLIN | POLLHUP))
                read_control();
        }
        pump_pty((fds[1].revents & POLLIN) != 0);
        if (wall_ns() - last_save > 50000000LL) {
            eeprom_save_if_changed();
            last_save = wall_ns();
        }
        if (!input_open && wall_ns() - last_alive > 1000000000LL) {
            note("alive %ld", servo.width_us);
            last_alive = wall_ns();
        }
    }
    eeprom_save_if_changed();
    return 0;
}
