/* CRC routines shared by the host protocol and the N100 parser (portable C99).
 *
 *   CRC-16/CCITT-FALSE  poly 0x1021 init 0xFFFF  check("123456789") = 0x29B1
 *   CRC-16/XMODEM       poly 0x1021 init 0x0000  check("123456789") = 0x31C3
 *   CRC-8/MAXIM         poly 0x31 reflected, init 0  check("123456789") = 0xA1
 */
#ifndef TCAWRIST_CRC_H
#define TCAWRIST_CRC_H

#include <stddef.h>
#include <stdint.h>

#define CRC16_CCITT_FALSE_INIT 0xFFFFu
#define CRC16_XMODEM_INIT 0x0000u

/* Continue a non-reflected poly-0x1021 CRC-16 over n bytes. */
uint16_t crc16_1021_update(uint16_t crc, const uint8_t *data, size_t n);
uint16_t crc16_ccitt_false(const uint8_t *data, size_t n);
uint16_t crc16_xmodem(const uint8_t *data, size_t n);
uint8_t crc8_maxim(const uint8_t *data, size_t n);

#endif
