"""The run manifest: a small JSON file beside the MCAP (``RUN.mcap`` -> ``RUN.manifest.json``).

It says which steps of the run finished (index, parameters, host-time span) and whether the run is
``running``, ``finished`` or ``aborted`` (with a reason) — what a resume needs, readable without
opening the MCAP. Every save is atomic (write ``.tmp``, fsync, ``os.replace``), so a crash leaves the
previous or the new manifest, never a half-written one.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from rig.recorder.errors import ManifestError

MANIFEST_VERSION = 1
Status = Literal["running", "finished", "aborted"]


def manifest_path_for(mcap_path: str | os.PathLike) -> Path:
    """``RUN.mcap`` -> ``RUN.manifest.json`` (same folder)."""
    p = Path(mcap_path)
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name
    return p.with_name(stem + ".manifest.json")


def _now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class StepRecord(BaseModel):
    """One finished step: its campaign index, parameters and host-monotonic span [t_start_ns, t_end_ns]."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=0)
    parameters: dict[str, Any] = Field(default_factory=dict)
    t_start_ns: int = Field(ge=0)
    t_end_ns: int = Field(ge=0)

    @model_validator(mode="after")
    def _span(self) -> "StepRecord":
        if self.t_end_ns < self.t_start_ns:
            raise ValueError(f"t_end_ns ({self.t_end_ns}) must be >= t_start_ns ({self.t_start_ns})")
        return self


class RunManifest(BaseModel):
    """Manifest of one run. Create with :meth:`create`, update with :meth:`add_step`, :meth:`finish`,
    :meth:`abort` (each saves atomically), read with :meth:`load`."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    version: int = Field(default=MANIFEST_VERSION, ge=1, le=MANIFEST_VERSION)
    run_id: str = Field(min_length=1)
    mcap_file: str = Field(min_length=1, description="MCAP file name, relative to the manifest's folder")
    status: Status = "running"
    reason: str | None = None
    created_utc: str = Field(default_factory=_now_iso)
    updated_utc: str = Field(default_factory=_now_iso)
    steps: list[StepRecord] = Field(default_factory=list)
    extra: dict[str, Any] = Field(default_factory=dict)

    _path: Path | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _consistent(self) -> "RunManifest":
        if self.status == "aborted" and not self.reason:
            raise ValueError("status 'aborted' needs a reason")
        seen: set[int] = set()
        for s in self.steps:
            if s.index in seen:
                raise ValueError(f"step index {s.index} appears twice in steps")
            seen.add(s.index)
        return self

    # ---- construction -------------------------------------------------------------------------------
    @classmethod
    def create(cls, mcap_path: str | os.PathLike, run_id: str | None = None, *, save: bool = True, **extra: Any) -> "RunManifest":
        """A new ``running`` manifest for ``mcap_path`` (saved beside it unless ``save=False``)."""
        p = Path(mcap_path)
        rid = run_id or (p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name)
        m = cls(run_id=rid, mcap_file=p.name, extra=extra)
        m._path = manifest_path_for(p)
        if save:
            m.save()
        return m

    @property
    def path(self) -> Path | None:
        return self._path

    @property
    def mcap_path(self) -> Path | None:
        return None if self._path is None else self._path.with_name(self.mcap_file)

    @property
    def finished_indices(self) -> set[int]:
        return {s.index for s in self.steps}

    # ---- updates ------------------------------------------------------------------------------------
    def add_step(self, index: int, parameters: dict[str, Any], t_start_ns: int, t_end_ns: int, *, save: bool = True) -> StepRecord:
        """Record a finished step (and save)."""
        if self.status != "running":
            raise ManifestError(f"run {self.run_id} is {self.status}; cannot add step {index}")
        if index in self.finished_indices:
            raise ManifestError(f"run {self.run_id}: step {index} is already recorded as finished")
        try:
            step = StepRecord(index=index, parameters=dict(parameters), t_start_ns=t_start_ns, t_end_ns=t_end_ns)
        except ValidationError as exc:
            raise ManifestError(f"run {self.run_id}: step {index}: {_first_error(exc)}") from None
        self.steps = [*self.steps, step]
        if save:
            self.save()
        return step

    def finish(self, *, save: bool = True) -> None:
        self.reason = None
        self.status = "finished"
        if save:
            self.save()

    def abort(self, reason: str, *, save: bool = True) -> None:
        if not reason:
            raise ManifestError("abort needs a non-empty reason")
        self.reason = reason
        self.status = "aborted"
        if save:
            self.save()

    # ---- I/O ----------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike | None = None) -> Path:
        """Write atomically to ``path`` (default: where it was created or loaded from)."""
        target = Path(path) if path is not None else self._path
        if target is None:
            raise ManifestError(f"run {self.run_id}: no manifest path; pass one to save()")
        self.updated_utc = _now_iso()
        text = json.dumps(self.model_dump(mode="json"), indent=2, sort_keys=False) + "\n"
        tmp = target.with_name(target.name + ".tmp")
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except OSError as exc:
            raise ManifestError(f"cannot write manifest {target}: {exc.strerror}; check the folder and free space") from None
        self._path = target
        return target

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RunManifest":
        """Read and validate; :class:`ManifestError` names the file and the bad field."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ManifestError(f"{p}: manifest not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ManifestError(f"{p}: cannot read manifest ({exc})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ManifestError(f"{p}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
        if not isinstance(data, dict):
            raise ManifestError(f"{p}: manifest must be a JSON object, got {type(data).__name__}")
        try:
            m = cls.model_validate(data)
        except ValidationError as exc:
            raise ManifestError(f"{p}: {_first_error(exc)}") from None
        m._path = p
        return m


def _first_error(exc: ValidationError) -> str:
    errs = exc.errors()
    parts = []
    for e in errs[:3]:
        loc = ".".join(str(x) for x in e.get("loc", ())) or "(manifest)"
        msg = e.get("msg", "invalid").removeprefix("Value error, ")
        parts.append(f"field {loc}: {msg}")
    more = f" (+{len(errs) - 3} more)" if len(errs) > 3 else ""
    return "; ".join(parts) + more
