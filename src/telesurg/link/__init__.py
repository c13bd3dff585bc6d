"""The tele-operation link: a secure, congestion-controlled UDP transport.

The wire between master and slave (the paper's section 2.8 and Fig. 6; the
bidirectional transport of its reference 44, Wirz et al. 2009):

* a versioned binary packet format with float32 fields
  (:mod:`~telesurg.link._wire`; the protocol's reference is ``docs/link.md``);
* security from ``cryptography``: a one-round-trip handshake proving both ends
  hold the pre-shared key and deriving fresh per-session, per-direction keys
  (HKDF over the PSK, both nonces and an X25519 exchange), ChaCha20-Poly1305 on
  every packet with the header as associated data, and an RFC 6479 anti-replay
  window;
* delay-based congestion control after BTP (LEDBAT/GCC-style), with loss-based
  AIMD and a fixed rate to compare;
* :class:`Endpoint`, one end of the link (non-blocking, injectable socket and
  clock);
* :class:`NetemProxy`, a live impairment relay applying the channel model of
  :mod:`telesurg.channel` and a bottleneck of stated capacity with a drop-tail
  queue, and :func:`flood`, bounded background traffic (loopback only).

A bit flipped on the wire now fails the tag and becomes a loss.  Wrong
*values* (a glitching sensor, an erroneous command: the paper's "human error")
still arrive authenticated, so the predictors' rejection stays necessary.
"""

from ._bottleneck import Bottleneck
from ._congestion import (
    AimdRate,
    DelayBasedRate,
    FixedRate,
    QueueDelayEstimator,
    RateController,
    make_rate_controller,
)
from ._crypto import Initiator, Responder, SessionCipher
from ._endpoint import Endpoint, Received, UdpSocket
from ._flood import flood
from ._keyfile import generate_keyfile, load_keyfile
from ._netem import NetemConfig, NetemProxy
from ._replay import ReplayWindow
from ._wire import (
    DROP_GROUPS,
    HEADER_LEN,
    Button,
    Command,
    Drop,
    Flag,
    Header,
    MsgType,
    PacketRejected,
    Reasoned,
    SafetyState,
    State,
    Status,
)

__all__ = [
    "AimdRate",
    "Bottleneck",
    "Button",
    "Command",
    "DROP_GROUPS",
    "DelayBasedRate",
    "Drop",
    "Endpoint",
    "FixedRate",
    "Flag",
    "HEADER_LEN",
    "Header",
    "Initiator",
    "MsgType",
    "NetemConfig",
    "NetemProxy",
    "PacketRejected",
    "QueueDelayEstimator",
    "RateController",
    "Reasoned",
    "Received",
    "ReplayWindow",
    "Responder",
    "SafetyState",
    "SessionCipher",
    "State",
    "Status",
    "UdpSocket",
    "flood",
    "generate_keyfile",
    "load_keyfile",
    "make_rate_controller",
]
