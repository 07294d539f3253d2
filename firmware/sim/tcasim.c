/* simavr harness for the tcawrist firmware (host tool, not firmware).
 *
 *   tcasim build/tcawrist.elf script.txt
 *
 * Runs the ELF on a simulated ATmega2560 @ 16 MHz and executes a script of
 * simulated-time events, one per line:
 *
 *   send  <ms> <hex>   queue bytes for USART0 (host link)
 *   imu   <ms> <hex>   queue bytes for USART1 (N100 link)
 *   imu2, imu3 <ms> <hex>  the same for USART2, USART3 (an arm's modules 2 and 3)
 * (simavr delivers queued bytes at the configured baud rate; the harness only
 * follows the UART's XON/XOFF fifo flow control.)
 *   probe <ms>         print "probe <ms> <OCR of channels 0..11>"
 *   timers <ms>        print "timers <ms> <ICR4 ICR3 ICR5 ICR1> <TCCR4B TCCR3B TCCR5B TCCR1B>"
 *                      (the timers of channel groups 0-2, 3-5, 6-8, 9-11)
 *   ext   <ms> <port> <bit> <level>     drive an input pin (e.g. "ext 100 K 0 1")
 *   square <ms> <port> <bit> <hz> <end_ms>  a square wave of <hz> on an input pin from
 *                      <ms> to <end_ms> (a fan's tachometer: 2 pulses per revolution)
 *   poke  <ms> <addr> <value>   write a data-space register as the CPU would (fault
 *                      injection, e.g. "poke 900 0x45 0" stops Timer0)
 *   end   <ms>         stop the simulation
 *
 * Every frame the firmware sends on USART0 is printed as "rx <ms> <hex>" (a
 * frame ends with its 0x00 delimiter). Lines must be sorted by time.
 *
 * Pin levels: after every instruction that wrote one of the registers involved (and
 * after a reset) the harness derives the level of each channel's pin from them, as the datasheet defines it (simavr's own PWM pin model
 * sets the pin at TOP even with OCR = 0): an input is low (the gate pull-down); an
 * output whose compare unit is connected is high iff it produces pulses (non-inverting:
 * OCR > 0; inverting: OCR < TOP; toggle: always); otherwise it is the PORT bit. Each
 * change is printed as "pin <us> <channel> <level>", starting with every channel's
 * level at cycle 0. "reset <us>" is printed whenever the CPU restarts at address 0
 * (for example after a watchdog reset).
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>

#define F_CPU 16000000UL
#define MAX_EVENTS 4096

typedef struct {
    char kind; /* 's' send, 'i'/'2'/'3' imu (USART1/2/3), 'p' probe, 'e' end, 't' timers,
                  'x' ext, 'q' square, 'w' poke */
    uint64_t cycle;
    uint32_t ms;
    uint8_t *data;
    size_t n;
} event_t;

typedef struct {
    uint8_t buf[1 << 16];
    size_t head, tail;
    volatile int xon; /* simavr's UART input fifo has room */
    avr_irq_t *input;
} feeder_t;

static event_t events[MAX_EVENTS];
static int n_events;

/* square waves on input pins */
typedef struct {
    char port;
    uint8_t bit, level;
    uint64_t next, half, end;
} square_t;
#define MAX_SQUARES 8
static square_t squares[MAX_SQUARES];
static int n_squares;
static uint8_t rxbuf[4096];
static size_t rxlen;
static avr_t *avr;

/* the firmware's channel map (firmware/src/main.c) */
typedef struct {
    uint16_t ddr, port;
    uint8_t bit;
    uint16_t tccra, ocr, icr;
    uint8_t com_shift;
} chan_t;
enum { DDRB_ = 0x24, PORTB_ = 0x25, DDRE_ = 0x2D, PORTE_ = 0x2E, DDRH_ = 0x101, PORTH_ = 0x102,
       DDRL_ = 0x10A, PORTL_ = 0x10B };
static const chan_t CH[12] = {
    {DDRH_, PORTH_, 3, 0xA0, 0xA8, 0xA6, 6},  {DDRH_, PORTH_, 4, 0xA0, 0xAA, 0xA6, 4},
    {DDRH_, PORTH_, 5, 0xA0, 0xAC, 0xA6, 2},  {DDRE_, PORTE_, 3, 0x90, 0x98, 0x96, 6},
    {DDRE_, PORTE_, 4, 0x90, 0x9A, 0x96, 4},  {DDRE_, PORTE_, 5, 0x90, 0x9C, 0x96, 2},
    {DDRL_, PORTL_, 3, 0x120, 0x128, 0x126, 6}, {DDRL_, PORTL_, 4, 0x120, 0x12A, 0x126, 4},
    {DDRL_, PORTL_, 5, 0x120, 0x12C, 0x126, 2}, {DDRB_, PORTB_, 5, 0x80, 0x88, 0x86, 6},
    {DDRB_, PORTB_, 6, 0x80, 0x8A, 0x86, 4},  {DDRB_, PORTB_, 7, 0x80, 0x8C, 0x86, 2},
};

static uint32_t now_ms(void)
{
    return (uint32_t)(avr->cycle / (F_CPU / 1000UL));
}

static uint64_t now_us(void)
{
    return avr->cycle / (F_CPU / 1000000UL);
}

static uint16_t rd16(uint16_t a)
{
    return (uint16_t)(avr->data[a] | (avr->data[a + 1] << 8));
}

static uint16_t pin_levels(void)
{
    uint16_t m = 0;
    for (int i = 0; i < 12; i++) {
        const chan_t *c = &CH[i];
        int level;
        if (!((avr->data[c->ddr] >> c->bit) & 1))
            level = 0;
        else {
            int com = (avr->data[c->tccra] >> c->com_shift) & 3;
            uint16_t ocr = rd16(c->ocr), top = rd16(c->icr);
            if (com == 2)
                level = ocr > 0;
            else if (com == 3)
                level = ocr < top;
            else if (com == 1)
                level = 1;
            else
                level = (avr->data[c->port] >> c->bit) & 1;
        }
        m |= (uint16_t)(level << i);
    }
    return m;
}

static volatile int pins_dirty = 1;

static void on_reg_write(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    pins_dirty = 1;
}

/* every register pin_levels() reads */
static void watch_pin_registers(void)
{
    uint16_t regs[7 * 12];
    int n = 0;
    for (int i = 0; i < 12; i++) {
        regs[n++] = CH[i].ddr;
        regs[n++] = CH[i].port;
        regs[n++] = CH[i].tccra;
        regs[n++] = CH[i].ocr;
        regs[n++] = (uint16_t)(CH[i].ocr + 1);
        regs[n++] = CH[i].icr;
        regs[n++] = (uint16_t)(CH[i].icr + 1);
    }
    for (int i = 0; i < n; i++) {
        int seen = 0;
        for (int j = 0; j < i; j++)
            seen |= regs[j] == regs[i];
        if (!seen)
            avr_irq_register_notify(avr_iomem_getirq(avr, regs[i], NULL, AVR_IOMEM_IRQ_ALL),
                                    on_reg_write, NULL);
    }
}

/* write as the CPU would: through the peripheral's write handler if it has one */
static void poke(uint16_t addr, uint8_t v)
{
    if (addr >= 0x20 && addr < 0x20 + MAX_IOs) {
        avr_io_addr_t io = AVR_DATA_TO_IO(addr);
        if (avr->io[io].w.c) {
            avr->io[io].w.c(avr, addr, v, avr->io[io].w.param);
            return;
        }
    }
    avr->data[addr] = v;
}

static void uart0_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (rxlen < sizeof rxbuf)
        rxbuf[rxlen++] = (uint8_t)value;
    if ((uint8_t)value == 0 || rxlen == sizeof rxbuf) {
        printf("rx %u ", now_ms());
        for (size_t i = 0; i < rxlen; i++)
            printf("%02x", rxbuf[i]);
        printf("\n");
        rxlen = 0;
    }
}

static void feeder_push(feeder_t *f, const uint8_t *d, size_t n)
{
    for (size_t i = 0; i < n && f->head - f->tail < sizeof f->buf; i++)
        f->buf[(f->head++) % sizeof f->buf] = d[i];
}

/* simavr paces reception itself; we only respect its fifo flow control. */
static void feeder_poll(feeder_t *f)
{
    while (f->xon && f->tail != f->head)
        avr_raise_irq(f->input, f->buf[(f->tail++) % sizeof f->buf]);
}

static void on_xon(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    ((feeder_t *)param)->xon = 1;
}

static void on_xoff(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    ((feeder_t *)param)->xon = 0;
}

static int parse_script(const char *path)
{
    FILE *fp = fopen(path, "r");
    char line[16384];
    if (!fp)
        return -1;
    while (fgets(line, sizeof line, fp) && n_events < MAX_EVENTS) {
        char kind[16], hex[16384] = "";
        unsigned ms, addr, val;
        if (line[0] == '#' || sscanf(line, "%15s %u %16383s", kind, &ms, hex) < 2)
            continue;
        event_t *e = &events[n_events++];
        e->kind = kind[0];
        e->ms = ms;
        e->cycle = (uint64_t)ms * (F_CPU / 1000UL);
        if (strcmp(kind, "ext") == 0 || strcmp(kind, "square") == 0) {
            char port;
            unsigned bit, v, end = 0;
            int got = sscanf(line, "%15s %u %c %u %u %u", kind, &ms, &port, &bit, &v, &end);
            if (got < 5 || bit > 7 || (kind[0] == 's' && got != 6))
                return -1;
            e->kind = kind[0] == 'e' ? 'x' : 'q';
            e->n = 6;
            e->data = malloc(8);
            e->data[0] = (uint8_t)port;
            e->data[1] = (uint8_t)bit;
            memcpy(e->data + 2, &v, 4); /* level, or frequency in Hz */
            if (e->kind == 'q') {
                e->data = realloc(e->data, 12);
                memcpy(e->data + 6, &end, 4);
            }
            continue;
        }
        if (strcmp(kind, "imu2") == 0 || strcmp(kind, "imu3") == 0)
            e->kind = kind[3];
        if (strcmp(kind, "timers") == 0) {
            e->kind = 't';
            e->n = 0;
            e->data = NULL;
            continue;
        }
        if (strcmp(kind, "poke") == 0) { /* poke <ms> <addr> <value> */
            if (sscanf(line, "%15s %u %x %x", kind, &ms, &addr, &val) != 4)
                return -1;
            e->kind = 'w';
            e->n = 3;
            e->data = malloc(3);
            e->data[0] = (uint8_t)addr;
            e->data[1] = (uint8_t)(addr >> 8);
            e->data[2] = (uint8_t)val;
            continue;
        }
        e->n = strlen(hex) / 2;
        e->data = malloc(e->n + 1);
        for (size_t i = 0; i < e->n; i++) {
            unsigned v;
            sscanf(hex + 2 * i, "%2x", &v);
            e->data[i] = (uint8_t)v;
        }
    }
    fclose(fp);
    return 0;
}

int main(int argc, char **argv)
{
    static feeder_t host, imu, imu2, imu3;
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (argc < 3 || elf_read_firmware(argv[1], &fw) != 0 || parse_script(argv[2]) != 0) {
        fprintf(stderr, "usage: tcasim firmware.elf script.txt\n");
        return 2;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr) {
        fprintf(stderr, "simavr has no atmega2560 core\n");
        return 2;
    }
    avr_init(avr);
    fw.frequency = F_CPU;
    avr_load_firmware(avr, &fw);
    avr->frequency = F_CPU;
    avr->log = 0;

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('1'), &flags);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('2'), &flags);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('3'), &flags);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart0_out, NULL);
    host.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    imu.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
    imu2.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('2'), UART_IRQ_INPUT);
    imu3.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('3'), UART_IRQ_INPUT);
    const char names[4] = {'0', '1', '2', '3'};
    feeder_t *feeders[4] = {&host, &imu, &imu2, &imu3};
    for (int k = 0; k < 4; k++) {
        feeders[k]->xon = 1;
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(names[k]),
                                              UART_IRQ_OUT_XON), on_xon, feeders[k]);
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(names[k]),
                                              UART_IRQ_OUT_XOFF), on_xoff, feeders[k]);
    }

    int next = 0;
    watch_pin_registers();
    uint16_t levels = pin_levels();
    avr_flashaddr_t prev_pc = avr->pc;
    for (int i = 0; i < 12; i++)
        printf("pin 0 %d %d\n", i, (levels >> i) & 1);
    for (;;) {
        while (next < n_events && avr->cycle >= events[next].cycle) {
            event_t *e = &events[next++];
            if (e->kind == 's')
                feeder_push(&host, e->data, e->n);
            else if (e->kind == 'i')
                feeder_push(&imu, e->data, e->n);
            else if (e->kind == '2')
                feeder_push(&imu2, e->data, e->n);
            else if (e->kind == '3')
                feeder_push(&imu3, e->data, e->n);
            else if (e->kind == 'p') {
                printf("probe %u", e->ms);
                for (int i = 0; i < 12; i++)
                    printf(" %u", rd16(CH[i].ocr));
                printf("\n");
            } else if (e->kind == 't') {
                printf("timers %u %u %u %u %u %u %u %u %u\n", e->ms, rd16(0xA6), rd16(0x96),
                       rd16(0x126), rd16(0x86), avr->data[0xA1], avr->data[0x91],
                       avr->data[0x121], avr->data[0x81]);
            } else if (e->kind == 'x' || e->kind == 'q') {
                unsigned v;
                memcpy(&v, e->data + 2, 4);
                if (e->kind == 'x') {
                    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(e->data[0]),
                                                e->data[1]), v ? 1 : 0);
                } else if (n_squares < MAX_SQUARES && v > 0) {
                    unsigned end;
                    memcpy(&end, e->data + 6, 4);
                    square_t *q = &squares[n_squares++];
                    q->port = (char)e->data[0];
                    q->bit = e->data[1];
                    q->level = 1;
                    q->half = F_CPU / (2ull * v);
                    q->next = avr->cycle;
                    q->end = (uint64_t)end * (F_CPU / 1000UL);
                }
            } else if (e->kind == 'w') {
                poke((uint16_t)(e->data[0] | (e->data[1] << 8)), e->data[2]);
                pins_dirty = 1;
            } else if (e->kind == 'e') {
                fflush(stdout);
                return 0;
            }
        }
        feeder_poll(&host);
        feeder_poll(&imu);
        feeder_poll(&imu2);
        feeder_poll(&imu3);
        for (int k = 0; k < n_squares; k++) {
            square_t *q = &squares[k];
            while (q->next <= avr->cycle && q->next < q->end) {
                avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(q->port), q->bit),
                              q->level);
                q->level ^= 1u;
                q->next += q->half;
            }
        }
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            printf("crash %u state %d\n", now_ms(), state);
            return 1;
        }
        if (avr->pc == 0 && prev_pc != 0) {
            printf("reset %llu\n", (unsigned long long)now_us());
            pins_dirty = 1; /* the reset cleared the I/O registers without a write */
        }
        prev_pc = avr->pc;
        if (!pins_dirty)
            continue;
        pins_dirty = 0;
        uint16_t l = pin_levels();
        if (l != levels) {
            for (int i = 0; i < 12; i++)
                if (((l ^ levels) >> i) & 1)
                    printf("pin %llu %d %d\n", (unsigned long long)now_us(), i, (l >> i) & 1);
            levels = l;
        }
    }
}
