"""The HLC<->LLC serial protocol: framing, message catalog, codecs, link supervision.

    errors.py    the one exception tree (ProtocolError: EncodeError, DecodeError and its kinds)
    cobs.py      Consistent Overhead Byte Stuffing: 0x00 only as the frame delimiter
    fields.py    wire types and field specs, compiled per-field packers and unpackers
    catalog.py   every message, written once (frozen dataclasses), and SCHEMA_HASH
    codec.py     encode(msg, seq, credit, ack) -> wire bytes; FrameDecoder for the byte stream
    docgen.py    docs/PROTOCOL.md rendered from the catalog
    session.py   handshake, supervision, latest-value state, transactions, credit
    transport.py, emulator.py, relay.py, lockstep.py   carrying the bytes: ports, the
                 emulated line, the relay between processes, the lockstep loop

Everything up to session.py is a functional core (no I/O). The wire format, every message
and the link budget are in docs/PROTOCOL.md.
"""
