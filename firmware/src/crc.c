#include "crc.h"

uint16_t crc16_1021_update(uint16_t crc, const uint8_t *data, size_t n)
{
    /* Byte-wise form of the MSB-first 0x1021 CRC (no table: small flash/RAM). */
    for (size_t i = 0; i < n; i++) {
        crc = (uint16_t)((crc >> 8) | (crc << 8));
        crc ^= data[i];
        crc ^= (uint16_t)((crc & 0xFFu) >> 4);
        crc ^= (uint16_t)(crc << 12);
        crc ^= (uint16_t)((crc & 0xFFu) << 5);
    }
    return crc;
}

uint16_t crc16_ccitt_false(const uint8_t *data, size_t n)
{
    return crc16_1021_update(CRC16_CCITT_FALSE_INIT, data, n);
}

uint16_t crc16_xmodem(const uint8_t *data, size_t n)
{
    return crc16_1021_update(CRC16_XMODEM_INIT, data, n);
}

uint8_t crc8_maxim(const uint8_t *data, size_t n)
{
    uint8_t crc = 0;
    for (size_t i = 0; i < n; i++) {
        crc ^= data[i];
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 1u) ? (uint8_t)((crc >> 1) ^ 0x8Cu) : (uint8_t)(crc >> 1);
    }
    return crc;
}
