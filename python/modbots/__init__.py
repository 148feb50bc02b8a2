"""modbots from Python: genomes, evaluation and stored runs of the modbots system.

modbots co-evolves the bodies and brains of modular robots (Kvalsund, Glette and Veenstra,
ALIFE 2022). This package is built from the project's own Rust crates: a genome made, mutated
or evaluated here is the command line's, bit for bit.

    >>> import modbots
    >>> genomes = [modbots.Genome.random("sine", seed=1, index=k) for k in range(10)]
    >>> results = modbots.evaluate(genomes, threads=2)
    >>> modbots.run("runs/sine-seed1", controller="sine", seed=1, generations=20,
    ...             progress=lambda row: print(row["generation"], row["best_so_far"]))
    >>> run = modbots.open_run("runs/sine-seed1")
    >>> run.generations()[["generation", "max", "best_so_far"]]

See docs/python.md in the repository.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Optional

from ._modbots import (
    MODEL_VERSION,
    Client,
    Evaluation,
    Genome,
    GenomeError,
    Module,
    RunStore,
    ServiceError,
    Settings,
    StoreError,
    StoreInUseError,
    Watch,
    __version__,
    evaluate,
    read_genomes,
    resume,
    run,
    write_genomes,
    write_gltf,
)
from . import _modbots

__all__ = [
    "MODEL_VERSION",
    "Client",
    "Evaluation",
    "Genome",
    "GenomeError",
    "Individual",
    "Module",
    "Run",
    "RunStore",
    "ServiceError",
    "Settings",
    "StoreError",
    "StoreInUseError",
    "Watch",
    "__version__",
    "evaluate",
    "open_run",
    "read_genomes",
    "resume",
    "run",
    "trace",
    "write_genomes",
    "write_gltf",
    "write_svg",
]

# Columns whose values may be missing, by the type of the present ones.
_OPTIONAL_INTS = {"best_so_far_generation", "best_so_far_index", "parent"}
_FLAGS = {"early_stopped", "cached"}


def _table(columns: dict[str, list], pandas: Optional[bool] = None) -> Any:
    """Named columns as a pandas DataFrame, or as a dict of NumPy arrays without pandas.

    Missing floats are NaN; missing integers are pandas' nullable Int64 (NumPy: float with
    NaN); 0/1 flags are booleans.
    """
    import numpy as np

    try:
        import pandas as pd
    except ImportError:
        if pandas:
            raise
        pd = None
    if pandas is False:
        pd = None
    arrays: dict[str, Any] = {}
    for name, values in columns.items():
        if name in _FLAGS:
            arrays[name] = np.asarray(values, dtype=bool)
        elif name in _OPTIONAL_INTS:
            if pd is not None:
                arrays[name] = pd.array(values, dtype="Int64")
            else:
                arrays[name] = np.asarray(
                    [np.nan if v is None else v for v in values], dtype=float
                )
        elif values and isinstance(next((v for v in values if v is not None), None), str):
            arrays[name] = np.asarray(values, dtype=object)
        elif values and any(isinstance(v, float) or v is None for v in values):
            arrays[name] = np.asarray(
                [np.nan if v is None else v for v in values], dtype=float
            )
        else:
            arrays[name] = np.asarray(values)
    if pd is None:
        return arrays
    return pd.DataFrame(arrays, columns=list(columns))


def trace(genome: Genome, settings: Optional[Settings] = None, pandas: Optional[bool] = None):
    """One episode of `genome` with its trace, as `modbots-worker eval --trace` writes it.

    Returns (evaluation, table): one row per module per control step with the columns step, t,
    module, sensor_0..2, output, action, target_angle, joint_angle, root_x, root_y, root_z; a
    pandas DataFrame, or a dict of NumPy arrays when pandas is not installed (or pandas=False).
    """
    evaluation, columns = _modbots.trace_columns(genome, settings)
    return evaluation, _table(columns, pandas)


def write_svg(genome: Genome, path: "os.PathLike[str] | str", title: Optional[str] = None) -> None:
    """Writes the body tree of `genome` as an SVG diagram (as `modbots replay --svg`)."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(genome.to_svg(title))


@dataclass(frozen=True)
class Individual:
    """A stored individual: its place in the run, its genome and its stored evaluation."""

    generation: int
    index: int
    genome: Genome
    evaluation: Evaluation


class Run:
    """A run directory opened read-only, as `modbots export` reads it.

    Raises StoreInUseError while a master runs it, StoreError for a directory without a
    readable store. Use it as a context manager, or call close().
    """

    def __init__(self, directory: "os.PathLike[str] | str"):
        self._store = RunStore(os.fspath(directory))

    @property
    def directory(self) -> str:
        return os.fspath(self._store.directory)

    @property
    def config(self) -> dict:
        """The experiment configuration, every field resolved."""
        return json.loads(self._store.config_json())

    @property
    def config_toml(self) -> str:
        """The configuration as the TOML `modbots run --config` reads."""
        return self._store.config_toml()

    def meta(self, key: str) -> Optional[str]:
        """A value of the store's meta table ("outcome", "engine", "code_version", ...)."""
        return self._store.meta(key)

    @property
    def last_generation(self) -> Optional[int]:
        return self._store.last_generation()

    def generations(self, pandas: Optional[bool] = None):
        """One row per committed generation: the columns of `modbots export`'s generations.csv."""
        return _table(self._store.generations(), pandas)

    def individuals(
        self, generation: Optional[int] = None, genomes: bool = True, pandas: Optional[bool] = None
    ):
        """The individuals of one generation, or of all: the columns of individuals.csv.

        With genomes=False the genome column (JSON text) is left out.
        """
        return _table(self._store.individuals(generation, genomes), pandas)

    def individual(self, generation: int, index: int) -> Optional[Individual]:
        found = self._store.individual(generation, index)
        return None if found is None else Individual(*found)

    def best(self, generation: Optional[int] = None) -> Optional[Individual]:
        """The best individual of `generation`, or of the whole run; None if all failed."""
        found = self._store.best(generation)
        return None if found is None else Individual(*found)

    def best_genome(self, generation: Optional[int] = None) -> Optional[Genome]:
        best = self.best(generation)
        return None if best is None else best.genome

    def close(self) -> None:
        self._store.close()

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<modbots.Run {self.directory!r}, last generation {self.last_generation}>"


def open_run(directory: "os.PathLike[str] | str") -> Run:
    """Opens a run directory read-only (see Run)."""
    return Run(directory)
