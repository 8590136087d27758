"""A node's power-on PDO layout as object dictionary defaults (``layout_overrides``).

What was the rest of this module (RPDO/TPDO handling, the plant's sample) is now
``pdo_engine`` and ``sample``; ``node`` and the package re-export ``layout_overrides``.
"""

from __future__ import annotations

from hilbridge.protocol import pdo
from hilbridge.protocol.constants import (
    OD_RPDO_COMM, OD_RPDO_MAP, OD_TPDO_COMM, OD_TPDO_MAP, PDO_COB_DISABLED, PDO_COB_NO_RTR, FunctionCode,
)

from . import pdo_rules
from .objects import Value


def layout_overrides(cfg: pdo.NodePdos, n_pdos: int = pdo_rules.N_PDOS) -> dict[tuple[int, int], Value]:
    """Dictionary defaults that make a node power up with ``cfg`` (as if it had been stored)."""
    out: dict[tuple[int, int], Value] = {}
    for comm, mapi, cfgs in ((OD_TPDO_COMM, OD_TPDO_MAP, cfg.tpdos), (OD_RPDO_COMM, OD_RPDO_MAP, cfg.rpdos)):
        for k in range(n_pdos):
            if k < len(cfgs):
                p = cfgs[k]
                out[(comm + k, 1)] = p.cob_entry
                out[(comm + k, 2)] = p.transmission_type
                out[(mapi + k, 0)] = len(p.mapping.entries)
                for j in range(1, 9):
                    es = p.mapping.entries
                    out[(mapi + k, j)] = es[j - 1].to_raw() if j <= len(es) else 0
            else:
                base = (FunctionCode.RPDO1 if comm == OD_RPDO_COMM else FunctionCode.TPDO1) + 0x100 * k
                out[(comm + k, 1)] = PDO_COB_DISABLED | PDO_COB_NO_RTR | (base + cfg.node_id)
    return out
