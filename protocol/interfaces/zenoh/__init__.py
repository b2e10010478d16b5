"""The ``zenoh`` python-can interface: ``wire`` (keys, frame payload), ``config`` (options,
loopback policy), ``mesh`` (the private authenticated mesh of a channel), ``binding`` (who may
send which id), ``inbox`` (the receive queue and its sender check), ``presence`` (who else
is on the channel) and ``bus`` (:class:`ZenohBus`)."""

from protocol.interfaces.zenoh.bus import DEFAULT_CHANNEL, ZenohBus

__all__ = ["DEFAULT_CHANNEL", "ZenohBus"]
