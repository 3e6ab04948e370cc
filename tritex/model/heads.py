"""The network's heads: what `TriTexNet.query` returns at a point, how it is trained, and how it becomes a colour.

A head is one record. `colour` (the paper's) regresses display RGB; `source_point` predicts the
point of the source a target point corresponds to and copies the source's texel there. Training,
the network and transfer ask the head, never its name. Light to import (torch only inside its
methods), so the workflow can read the palette rule at DAG build time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Head:
    name: str
    summary: str
    loss_label: str  # what the training log calls the head's loss
    trains_on_colours: bool  # its loss compares rendered colours with the source's views (MSE, L_app)
    snaps_to_palette: bool  # its colours may be snapped to a flat-coloured source's palette

    def output(self, raw, points):
        """The MLP's raw output at `points` -> the head's value: RGB in [0, 1], or a source point."""
        import torch

        return torch.sigmoid(raw) if self.trains_on_colours else raw + points.to(raw.dtype)

    def init_last_layer(self, layer) -> None:
        """The source-point head starts as the identity map (a zero offset): see `TriTexNet.query`."""
        if not self.trains_on_colours:
            import torch.nn as nn

            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def colours(self, values, source_point_colours):
        """Head values -> colours; `source_point_colours` maps source points to the source's colours."""
        return values if self.trains_on_colours else source_point_colours(values)


HEADS = {head.name: head for head in (
    Head("colour", "regress RGB at each point (the paper)", "MSE", trains_on_colours=True, snaps_to_palette=True),
    Head("source_point", "predict the source point, copy its texel", "point distance", trains_on_colours=False,
         snaps_to_palette=False),
)}
