"""Pydantic models of the REST API's requests and answers (they make the OpenAPI document)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

RunState = Literal["queued", "running", "succeeded", "failed", "cancelled", "interrupted"]
ID_PATTERN = r"^[0-9a-f]{32}$"
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"


class Problem(BaseModel):
    """An error answer: ``detail`` says what is wrong and with which input."""

    detail: str


class RunRequest(BaseModel):
    """A run to start. ``params`` are validated by the kind's model (see ``GET /kinds``).

    With ``items`` the run is a batch: one item per parameter set, executed through the batch executor
    (local process pool or Dask); ``params`` must then be empty.
    """

    model_config = ConfigDict(extra="forbid")

    kind: str = Field(..., max_length=64, examples=["selftest"])
    params: dict[str, Any] = Field(default_factory=dict)
    items: list[dict[str, Any]] | None = Field(None, min_length=1, max_length=10_000)


class RunCreated(BaseModel):
    id: str
    state: RunState


class RunInfo(BaseModel):
    id: str
    kind: str
    batch: bool
    state: RunState
    progress: float = Field(..., ge=0, le=1)
    message: str
    error: str | None
    result: Any | None
    params: Any
    created: float
    started: float | None
    finished: float | None
    worker_pid: int | None


class Event(BaseModel):
    seq: int
    time: float
    type: Literal["state", "progress"]
    data: dict[str, Any]


class Artifact(BaseModel):
    name: str
    size: int


class KindInfo(BaseModel):
    name: str
    available: bool
    reason: str
    description: str
    params_schema: dict[str, Any]


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    workers: int
    worker_restarts: int
    executor: str
    uptime_s: float


class VolumeInfo(BaseModel):
    id: str
    name: str
    format: str
    shape: list[int]
    spacing: list[float]
    dtype: str
    size: int
    sha256: str
    created: float


class SessionInfo(BaseModel):
    id: str
    name: str
    format: str
    version: int
    n_commands: int
    size: int
    created: float
    updated: float


class SessionSaved(SessionInfo):
    removed_fields: list[str] = Field(
        default_factory=list, description="identifying DICOM fields removed from the document (paths, no values)"
    )


class LogAppend(BaseModel):
    """One command of the browser session, appended to its autosave log."""

    command: dict[str, Any]


class LogAck(BaseModel):
    seq: int = Field(..., description="the command's number in the log (0-based); -1 for a final record")
    new: bool = Field(..., description="False if the same command was already recorded (a retry)")
    removed_fields: list[str] = Field(default_factory=list)


class LogContentsOut(BaseModel):
    commands: list[dict[str, Any]]
    final: dict[str, Any] | None
    truncated_tail: bool


class Subject(BaseModel):
    id: str
    group: str


class CohortInfo(BaseModel):
    name: str
    subjects: list[Subject]
