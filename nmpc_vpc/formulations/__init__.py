"""Transcriptions of NMPC problems into condensed QPs, one per module (docs/formulation.md §3).

- :mod:`.rti`: real-time iteration on any :class:`~nmpc_vpc.Problem` (``"rti"``);
- :mod:`.error`: the planar tracking error formulations ``"ltv"`` and ``"paper"``.

:mod:`.base` is what they share with the engine (:mod:`nmpc_vpc.condensing`).
"""

#: The formulations a tracking controller may choose (``NMPC(model, reference, ...)``).
FORMULATIONS = ("paper", "ltv", "rti")
