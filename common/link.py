"""The MAVLink link in one name: the contract (:mod:`rhcflight.common.contract`: ports, ids, the
message mapping, every encoder) and the transport (:mod:`rhcflight.common.transport`: the UDP
endpoint). Code that needs one of the two imports that one; ``link.X`` reads either."""

from __future__ import annotations

from .contract import *  # noqa: F401,F403
from .contract import __all__ as _contract
from .transport import *  # noqa: F401,F403
from .transport import __all__ as _transport

__all__ = [*_contract, *_transport]
