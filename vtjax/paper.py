"""The paper's Table I: its columns (sensors, agent variant, training DR), its evaluation rows
and protocols, and its numbers (`seed/visuotactile-rl.txt`, SPEC section 5).

    column_of(("camera", "tactile", "proprio"), "mp_drqv2", None)   # "vtp_mp"
    PAPER["door", "same", "vtp_mp"]                                  # (372.0, 1.0): mean, std
"""

from __future__ import annotations

import dataclasses

VTP = ("camera", "tactile", "proprio")
VP = ("camera", "proprio")
TP = ("tactile", "proprio")


@dataclasses.dataclass(frozen=True)
class Column:
    key: str
    label: str  # short, for plots
    group: str  # the paper's sensor group heading
    title: str  # the paper's column heading
    sensors: tuple[str, ...]
    variant: str  # agent variant of vtjax.config.VARIANTS (mp_drqv2 for the DR columns)
    train_dr: str | None


# The paper's Table I columns, in its order.
COLUMNS: tuple[Column, ...] = (
    Column("vp_mp", "Vis-Prop MP", "Visual-Proprio", "MP DrQv2", VP, "mp_drqv2", None),
    Column("vp_mp_dr_dyn", "Vis-Prop MP DR Dyn", "Visual-Proprio", "MP DrQv2 DR Dyn", VP, "mp_drqv2", "dynamics"),
    Column("vp_mp_dr_vis", "Vis-Prop MP DR Vis", "Visual-Proprio", "MP DrQv2 DR Vis", VP, "mp_drqv2", "visual"),
    Column("vtp_mp", "VTP MP", "Visual-Tactile-Proprio", "MP DrQv2", VTP, "mp_drqv2", None),
    Column("vtp_mp_dr_dyn", "VTP MP DR Dyn", "Visual-Tactile-Proprio", "MP DrQv2 DR Dyn", VTP, "mp_drqv2", "dynamics"),
    Column("vtp_mp_dr_vis", "VTP MP DR Vis", "Visual-Tactile-Proprio", "MP DrQv2 DR Vis", VTP, "mp_drqv2", "visual"),
    Column("vtp_sp", "VTP SP", "Visual-Tactile-Proprio", "SP DrQv2", VTP, "sp_drqv2", None),
    Column("vtp_tac_gate", "VTP Tac Gate", "Visual-Tactile-Proprio", "MP DrQv2 Tac Gate", VTP, "mp_drqv2_tac_gate",
           None),
    Column("vtp_no_tac_aug", "VTP w/o Tac Aug", "Visual-Tactile-Proprio", "MP DrQv2 w/o Tac Aug", VTP,
           "mp_drqv2_no_tac_aug", None),
    Column("vtp_cam_drop", "VTP Cam Drop", "Visual-Tactile-Proprio", "MP DrQv2 Cam Drop", VTP, "mp_drqv2_cam_drop",
           None),
    Column("vtp_drtd3", "VTP DrTD3", "Visual-Tactile-Proprio", "DrTD3", VTP, "drtd3", None),
    Column("tp_mp", "Tac-Prop MP", "Tactile-Proprio", "MP DrQv2", TP, "mp_drqv2", None),
)
COLUMN_BY_KEY = {c.key: c for c in COLUMNS}

# The paper's Table I (seed/visuotactile-rl.txt): mean ± std of the evaluation return, columns
# in COLUMNS order, "-" where the paper reports none. "training": 5 seeds x 5 episodes after
# 500,000 steps; the others: the best seed x 10 episodes.
_PAPER_TEXT = {
    "tactile_reach": {
        "training": "107±9 | - | 59±14 | 160±79 | - | 53±11 | 109±4 | 236±126 | 109±3 | 67±10 | 115±45 | 74±45",
        "same": "110±19 | - | 57±25 | 361±8 | - | 75±13 | 119±62 | 351±20 | 162±103 | 100±34 | - | 87±99",
        "dr_visual": "45±37 | - | 53±23 | 58±75 | - | 52±22 | 44±37 | 91±134 | 43±33 | 102±79 | - | -",
    },
    "door": {
        "training": "340±51 | 339±26 | 152±80 | 369±3 | 268±127 | 123±45 | 272±152 | 277±127 | 227±155 | 245±157 | "
                    "27±24 | 210±140",
        "same": "370±7 | 328±106 | 54±45 | 372±1 | 358±3 | 26±11 | 372±1 | 369±4 | 260±139 | 366±14 | - | 369±1",
        "dr_dynamics": "279±126 | 240±131 | 37±50 | 350±21 | 317±97 | 25±15 | 309±116 | 218±159 | 277±110 | "
                       "292±131 | - | 273±151",
        "dr_visual": "88±141 | 78±143 | 111±142 | 82±148 | 16±39 | 168±150 | 48±104 | 110±20 | 108±29 | 363±24 | - | "
                     "366±2",
    },
    "tactile_lift": {
        "training": "146±38 | - | - | 167±72 | 190±46 | 49±9 | - | 194±70 | 167±54 | 68±35 | 40±10 | 44±10",
        "same": "328±54 | - | - | 315±103 | 251±125 | 36±15 | - | 305±92 | 235±131 | 136±154 | - | 51±47",
        "dr_dynamics": "235±119 | - | - | 242±124 | 257±103 | 40±13 | - | 246±89 | 242±124 | 98±96 | - | 74±107",
        "dr_visual": "51±67 | - | - | 47±84 | 68±111 | 61±30 | - | 40±31 | 51±108 | 86±110 | - | 57±106",
    },
}


def _parse_paper() -> dict:
    out = {}
    for task, rows in _PAPER_TEXT.items():
        for row, text in rows.items():
            cells = [c.strip() for c in text.split("|")]
            assert len(cells) == len(COLUMNS), (task, row, len(cells))
            for col, cell in zip(COLUMNS, cells):
                if cell != "-":
                    mean, std = cell.split("±")
                    out[task, row, col.key] = (float(mean), float(std))
    return out


PAPER = _parse_paper()  # {(task, row, column key): (mean, std)}
# Variants that are mp_drqv2 trained under a DR (run.py --agent mp_drqv2_dr_dynamics == --dr dynamics).
_DR_VARIANTS = {"mp_drqv2_dr_dynamics": "dynamics", "mp_drqv2_dr_visual": "visual"}

# Evaluation rows: "training" is all seeds x 5 episodes in the training env; the others the
# best seed x 10 episodes (SPEC section 5).
PROTOCOLS = ("same", "dr_dynamics", "dr_visual")
PROTOCOL_DR = {"same": None, "dr_dynamics": "dynamics", "dr_visual": "visual"}
PROTOCOL_LABELS = {"training": "Training (all seeds)", "same": "Same", "dr_dynamics": "DR Dynamics",
                   "dr_visual": "DR Visual"}
TASK_LABELS = {"tactile_reach": "TactileReach", "door": "Door", "tactile_lift": "TactileLift"}


def column_of(sensors, variant: str, train_dr) -> str | None:
    """The Table I column key of a run, or None."""
    sensors = tuple(s for s in ("camera", "tactile", "proprio", "object") if s in tuple(sensors))
    if variant in _DR_VARIANTS:
        if train_dr not in (None, _DR_VARIANTS[variant]):
            return None
        variant, train_dr = "mp_drqv2", _DR_VARIANTS[variant]
    for c in COLUMNS:
        if (c.sensors, c.variant, c.train_dr) == (sensors, variant, train_dr):
            return c.key
    return None


__all__ = ["COLUMNS", "COLUMN_BY_KEY", "PAPER", "PROTOCOLS", "PROTOCOL_DR", "PROTOCOL_LABELS", "TASK_LABELS", "TP", "VP",
           "VTP", "Column", "column_of"]
