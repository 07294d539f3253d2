"""Interface to the physical rig (PC <-> Arduino Mega2560 firmware <-> TCAs, N100 IMU).

Submodules (import them directly; this package imports nothing eagerly):

* :mod:`tcawrist.hardware.crc` - CRC-16/CCITT-FALSE, CRC-16/XMODEM, CRC-8/MAXIM.
* :mod:`tcawrist.hardware.protocol` - host protocol messages, :func:`~.protocol.encode`
  and the incremental :class:`~.protocol.Decoder` (spec: ``docs/protocol.md``).
* :mod:`tcawrist.hardware.n100` - Wheeltec N100 FDILink frame parser and builder.
* :mod:`tcawrist.hardware.link` - the serial link: handshake after the DTR reset, powers,
  telemetry, reconnect, and an N100 reader for an IMU on its own USB adapter.
* :mod:`tcawrist.hardware.orientation` - IMU quaternion -> (theta, phi) with a calibration.
* :mod:`tcawrist.hardware.rig` - :class:`~.rig.RigPlant` (the plant interface of
  :mod:`tcawrist.sim`, in real time) and the closed loop on the rig.
* :mod:`tcawrist.hardware.emulator` - the rig emulator on a pseudo-terminal (digital twin
  behind the firmware protocol, fault injection).
* :mod:`tcawrist.hardware.runlog` - crash-safe incremental run log.
"""
