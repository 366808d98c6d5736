"""Peer retargeting libraries, run on the same target stream as our controllers and measured.

Example:
    >>> from qpretarget.peers import DEX_RETARGETING_METHODS
    >>> DEX_RETARGETING_METHODS
    ('position', 'vector')
"""

from .dex_retargeting import DEX_RETARGETING_METHODS as DEX_RETARGETING_METHODS
from .dex_retargeting import PeerRun as PeerRun
from .dex_retargeting import dex_retargeting_available as dex_retargeting_available
from .dex_retargeting import joint_smoothness as joint_smoothness
from .dex_retargeting import run_dex_retargeting as run_dex_retargeting
