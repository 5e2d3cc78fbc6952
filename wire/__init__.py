"""The wire contract of RACBOT-RT: the bottom layer everything else stands on.

- :mod:`racbot.wire.commands`: the motion commands (setPosition, setVelocity,
  halt) as plain validated values; imports nothing, so the sans-I/O
  controller obeys them without loading a codec.
- :mod:`racbot.wire.codec`: key expressions, every message type and their
  MessagePack encoding, with the strict bounded decoders (msgpack only).

It imports nothing else of ours and no Zenoh: the client library, the robot
process, the simulated field and the viewer all stand on it.
``protocol.md`` documents it for clients in any language.
"""
