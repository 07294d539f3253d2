/* simavr harness for the tcawrist firmware (host tool, not firmware).
 *
 *   tcasim build/tcawrist.elf script.txt
 *
 * Runs the ELF on a simulated ATmega2560 @ 16 MHz and executes a script of
 * simulated-time events, one per line:
 *
 *   send  <ms> <hex>   queue bytes for USART0 (host link)
 *   imu   <ms> <hex>   queue bytes for USART1 (N100 link)
 * (simavr delivers queued bytes at the configured baud rate; the harness only
 * follows the UART's XON/XOFF fifo flow control.)
 *   probe <ms>         print "probe <ms> <OCR of channels 0..11>"
 *   end   <ms>         stop the simulation
 *
 * Every frame the firmware sends on USART0 is printed as "rx <ms> <hex>" (a
 * frame ends with its 0x00 delimiter). Lines must be sorted by time.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_irq.h>

#define F_CPU 16000000UL
#define MAX_EVENTS 4096

typedef struct {
    char kind; /* 's' send, 'i' imu, 'p' probe, 'e' end */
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
static uint8_t rxbuf[4096];
static size_t rxlen;
static avr_t *avr;

static const uint16_t OCR_ADDR[12] = {0x88, 0x8A, 0x8C, 0x98, 0x9A, 0x9C,
                                      0xA8, 0xAA, 0xAC, 0x128, 0x12A, 0x12C};

static uint32_t now_ms(void)
{
    return (uint32_t)(avr->cycle / (F_CPU / 1000UL));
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
        unsigned ms;
        if (line[0] == '#' || sscanf(line, "%15s %u %16383s", kind, &ms, hex) < 2)
            continue;
        event_t *e = &events[n_events++];
        e->kind = kind[0];
        e->ms = ms;
        e->cycle = (uint64_t)ms * (F_CPU / 1000UL);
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
    static feeder_t host, imu;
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
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart0_out, NULL);
    host.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    imu.input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
    const char names[2] = {'0', '1'};
    feeder_t *feeders[2] = {&host, &imu};
    for (int k = 0; k < 2; k++) {
        feeders[k]->xon = 1;
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(names[k]),
                                              UART_IRQ_OUT_XON), on_xon, feeders[k]);
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ(names[k]),
                                              UART_IRQ_OUT_XOFF), on_xoff, feeders[k]);
    }

    int next = 0;
    for (;;) {
        while (next < n_events && avr->cycle >= events[next].cycle) {
            event_t *e = &events[next++];
            if (e->kind == 's')
                feeder_push(&host, e->data, e->n);
            else if (e->kind == 'i')
                feeder_push(&imu, e->data, e->n);
            else if (e->kind == 'p') {
                printf("probe %u", e->ms);
                for (int i = 0; i < 12; i++)
                    printf(" %u", avr->data[OCR_ADDR[i]] | (avr->data[OCR_ADDR[i] + 1] << 8));
                printf("\n");
            } else if (e->kind == 'e') {
                fflush(stdout);
                return 0;
            }
        }
        feeder_poll(&host);
        feeder_poll(&imu);
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            printf("crash %u state %d\n", now_ms(), state);
            return 1;
        }
    }
}
