"""The transfer methods: one record each, read by the CLI, the workflow, the schema test, the report and the benchmarks.

A method is a colour field over a target (points of its normalized frame -> display sRGB), built
from what the record says it needs. Adding a method is adding one record here and its field
builder; nothing else branches on a method's name. Light to import (the builders import their
modules when called): the Snakefile reads this table at DAG build time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Method:
    name: str
    summary: str  # one line, for --help and the report
    needs_model: bool  # a trained checkpoint (`tritex train`)
    needs_source: bool  # the source's normalized mesh and feature file
    reference_stands_in: bool  # without the source's files, the reference a checkpoint carries serves
    needs_map: bool  # the dense correspondence (`tritex correspond`)
    aligns: bool  # `align: auto` first moves the target to the source's frame
    snaps: bool  # `palette: source` may snap its colours to a flat-coloured source's (the head decides too)
    build: Callable  # (model, features, source, dense, path) -> colour field

    def uses_map(self, align: str) -> bool:
        """Whether a transfer by this method reads the map: its own, or the alignment's."""
        return self.needs_map or (self.aligns and align == "auto")

    def palette_applies(self, head) -> bool:
        """Whether `transfer.palette` shapes this method's colours, given the model's head (`tritex.model.heads`)."""
        return self.snaps and head.snaps_to_palette

    def uses_source(self, align: str) -> bool:
        """Whether the workflow hands this method the source's files."""
        return self.needs_source or self.reference_stands_in or (self.aligns and align == "auto")

    def missing(self, has_model: bool, has_source: bool) -> str | None:
        """What a transfer by this method lacks, given a model and the source's files, or None."""
        if self.needs_model and not has_model:
            return "a trained model checkpoint"
        if self.needs_source and not has_source:
            return "the source's normalized mesh and feature file"
        if self.reference_stands_in and not (has_source or has_model):
            return "the source's normalized mesh and feature file, or a model checkpoint"
        return None


def _network(model, features, source, dense, path):
    from tritex.transfer.network_field import network_field

    return network_field(model, features, source=source)


def _nn(model, features, source, dense, path):
    from tritex.transfer.nn_field import nn_field, source_nn_field

    return source_nn_field(source, features) if source is not None else nn_field(model, features)


def _fmap(model, features, source, dense, path):
    from tritex.transfer.fmap_field import fmap_or_nn_field

    return fmap_or_nn_field(source, features, dense, path)


METHODS = {method.name: method for method in (
    Method("network", "the paper's network: the target's features through the source's trained triplane network",
           needs_model=True, needs_source=False, reference_stands_in=False, needs_map=False, aligns=True, snaps=True,
           build=_network),
    Method("nn", "the colour of the source sample nearest in feature space (the paper's w/o network)",
           needs_model=False, needs_source=False, reference_stands_in=True, needs_map=False, aligns=True, snaps=False,
           build=_nn),
    Method("fmap", "the source's texel where a dense correspondence maps each point", needs_model=False,
           needs_source=True, reference_stands_in=False, needs_map=True, aligns=False, snaps=False, build=_fmap),
)}
NAMES = tuple(METHODS)
ALIGN_MODES = ("auto", "none")  # transfer.align
PALETTES = ("source", "none")  # transfer.palette


def method(name: str) -> Method:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    return METHODS[name]
