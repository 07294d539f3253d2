"""Interface to the physical rig (PC <-> Arduino Mega2560 firmware <-> TCAs, N100 IMU).

Submodules (import them directly; this package imports nothing eagerly):

* :mod:`tcawrist.hardware.crc` - CRC-16/CCITT-FALSE, CRC-16/XMODEM, CRC-8/MAXIM.
* :mod:`tcawrist.hardware.protocol` - host protocol messages, :func:`~.protocol.encode`
  and the incremental :class:`~.protocol.Decoder` (spec: ``docs/protocol.md``).
* :mod:`tcawrist.hardware.n100` - Wheeltec N100 FDILink frame parser and builder.
"""
