"""The transfer service process: canonical alignment and the texture-transfer network.

All torch and geometry work runs on one worker thread that owns the network and the exemplar
descriptors (computed at start-up); requests wait for it in the bus's bounded per-channel queue
(``max_concurrency`` in flight, ``max_pending`` queued), so several clients share one worker and
several replicas can serve the same key.
"""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Literal

import numpy as np

from database.weights import trained_weights
from shared.bus import RequestContext, ServiceError
from shared.errors import ErrorCode
from shared.service import Service, handles
from shared.settings import EnvSettings
from shared.wire.common import PartPair
from shared.wire.transfer import (
    Alignment,
    RetrievedExemplar,
    RetrieveReply,
    RetrieveRequest,
    TransferReply,
    TransferRequest,
)

log = logging.getLogger(__name__)

class TransferSettings(EnvSettings):
    """``AFT_TRANSFER_*``: weights, device, operator cache, which exemplars to load, lookup method."""

    ENV_PREFIX = "AFT_TRANSFER_"

    #: Default: the library's trained network (:func:`database.weights.trained_weights`).
    weights: Path = trained_weights()
    device: Literal["auto", "cpu", "cuda"] = "auto"
    cache_dir: Path = Path.home() / ".cache" / "aft-handover" / "operators"
    #: Exemplar ids to load; empty = the whole library.
    exemplars: list[str] = []
    #: The exemplar library folder (default: ``database/exemplars``).
    library_dir: Path | None = None
    method: Literal["diffusion_net", "xyz_nearest"] = "diffusion_net"
    #: Torch intra-op threads; default: the process's thread budget (``shared.threads``).
    threads: int | None = None
    #: Object classes whose entries (and entries built from them) are not loaded (leave-one-class-out).
    exclude_classes: list[str] = []
    #: Seed of a randomly initialised network of the trained one's architecture, used instead of its
    #: weights (the evaluation's "untrained network" row); ``None``: the trained weights.
    untrained_seed: int | None = None


def transfer_a_sample(transferer, method: str, n_points: int = 600) -> None:
    """One transfer of ``n_points`` of the first exemplar's own vertices, turned and moved, its result
    discarded (more than ``DENSE_EIG_MAX_V`` points, so the sparse eigensolver is the one that runs)."""
    from shared.geometry import axis_angle

    ex = next(iter(transferer.exemplars.values()))
    rng = np.random.default_rng(0)
    points = ex.vertices[rng.choice(len(ex.vertices), min(n_points, len(ex.vertices)), replace=False)]
    points = points @ axis_angle(np.array([0.0, 0.0, 1.0]), 0.5).T + np.array([0.5, 0.0, 0.7])
    transferer.transfer(points, ex.id, camera_position=np.array([0.0, 0.0, 1.5]), method=method)


def _pairs(pairs: list[PartPair]) -> list[tuple[str, str]]:
    return [(p.query_part, p.exemplar_part) for p in pairs]


class TransferService(Service):
    """Transfer: canonical alignment and the texture-transfer network (human-grasp affordance)."""

    name = "transfer"
    settings_model = TransferSettings

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.worker: ThreadPoolExecutor | None = None
        self.transferer = None
        self.shape_index = None
        self.human_parts: dict[str, list[str]] = {}
        #: each exemplar's human parts as indices into its part names (:func:`.retrieval.agree_on_ends`)
        self.held_parts: dict[str, list[int]] = {}
        self.tasks: dict[str, str] = {}
        self.device = "cpu"

    @property
    def cfg(self) -> TransferSettings:
        assert isinstance(self.settings, TransferSettings)
        return self.settings

    async def setup(self) -> None:
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="transfer-worker")
        await asyncio.get_running_loop().run_in_executor(self.worker, self._load)

    async def warm_up(self) -> None:
        """On the worker thread: one transfer of a sample of an exemplar's surface, so that the first
        request finds every code path (ARPACK, the robust Laplacian, torch's first forward)
        initialised and its memory in the heap."""
        if self.transferer is None or not self.transferer.exemplars:
            return
        try:
            await asyncio.get_running_loop().run_in_executor(self.worker, transfer_a_sample, self.transferer,
                                                             self.cfg.method)
        except Exception:  # a warm-up must never keep the service from serving
            log.warning("warm-up failed; the first request will be slower", exc_info=True)

    def _load(self) -> None:
        """On the worker thread: torch threads, the network and every exemplar's descriptors."""
        import torch

        from database.exemplars import load_library, without_classes
        from services.transfer.pipeline import Transferer
        from services.transfer.retrieval import ShapeIndex, held_part_indices
        from shared.threads import thread_budget

        torch.set_num_threads(thread_budget(threads=self.cfg.threads))
        self.device = ("cuda" if torch.cuda.is_available() else "cpu") if self.cfg.device == "auto" else self.cfg.device
        weights = self.cfg.weights if self.cfg.method == "diffusion_net" else None
        transferer = Transferer(weights, device=self.device, cache_dir=self.cfg.cache_dir)
        if self.cfg.untrained_seed is not None and transferer.model is not None:
            transferer.randomise(self.cfg.untrained_seed)
        wanted = set(self.cfg.exemplars)
        index = ShapeIndex()
        library = load_library(self.cfg.library_dir)
        missing = wanted - {ex.id for ex in library}
        if missing:
            raise RuntimeError(f"exemplars not in the library: {sorted(missing)}")
        for ex in without_classes(library, self.cfg.exclude_classes):
            if wanted and ex.id not in wanted:
                continue
            transferer.add_exemplar(ex.id, ex.object_class, list(ex.part_names), ex.vertices, ex.faces,
                                    ex.part_labels, ex.human_heat, ex.human_area)
            index.add(ex.id, ex.object_class, ex.vertices, ex.faces, ex.part_labels, len(ex.part_names))
            self.human_parts[ex.id] = list(ex.human_parts)
            self.held_parts[ex.id] = held_part_indices(ex.part_names, ex.human_parts)
            self.tasks[ex.id] = ex.task
        self.shape_index = index
        self.transferer = transferer
        log.info("transfer ready: %d exemplars, model %s on %s, %d torch threads", len(transferer.exemplars),
                 transferer.model_name, self.device, torch.get_num_threads())

    async def teardown(self) -> None:
        if self.worker is not None:
            self.worker.shutdown(wait=True, cancel_futures=True)

    def health_details(self) -> dict[str, str]:
        t = self.transferer
        return {"device": self.device, "method": self.cfg.method,
                "model": t.model_name if t else "loading", "exemplars": str(len(t.exemplars) if t else 0)}

    @handles("transfer")
    async def transfer(self, request: TransferRequest, ctx: RequestContext) -> TransferReply:
        t = self.transferer
        assert t is not None and self.worker is not None
        ex = t.exemplars.get(request.exemplar_id)
        if ex is None:
            raise ServiceError(ErrorCode.NOT_FOUND, f"no exemplar {request.exemplar_id!r}",
                               details={"known": sorted(t.exemplars)})
        if request.normals is not None and request.normals.shape != request.points.shape:
            raise ServiceError(ErrorCode.INVALID_ARGUMENT, f"normals {request.normals.shape} do not match "
                               f"points {request.points.shape}")
        centres = request.query_part_centres
        pairs = request.alignment_parts or [p for p in request.part_mapping if p.query_part in centres]
        unknown = sorted(({p.exemplar_part for p in pairs} | set(request.area_parts)) - set(ex.part_names))
        if unknown:
            raise ServiceError(ErrorCode.UNKNOWN_PART, f"exemplar {ex.id} has no part {unknown}",
                               details={"parts": ex.part_names})
        return await asyncio.get_running_loop().run_in_executor(self.worker, self._run, request, pairs)

    def _run(self, request: TransferRequest, pairs: list[PartPair]) -> TransferReply:
        """On the worker: the transfer (unusable geometry raises its coded ``DegenerateGeometry``)."""
        assert self.transferer is not None
        result = self.transferer.transfer(
            request.points, request.exemplar_id, pairs=_pairs(pairs),
            query_centres={k: np.asarray(v) for k, v in request.query_part_centres.items()},
            normals=request.normals, camera_position=request.camera_position, method=self.cfg.method,
            up=request.up, area_parts=request.area_parts)
        a = result.alignment
        T = a.transform
        return TransferReply(
            human_heat=result.heat.astype(np.float32), human_area=result.area.astype(bool),
            alignment=Alignment(T_exemplar_world=T.matrix(), rotation=T.rotation, translation_m=T.translation,
                                scale=T.scale, method=a.method, roll_deg=a.roll_deg, chamfer_m=a.chamfer,
                                axis_pairs=[PartPair(query_part=q, exemplar_part=e) for q, e in a.axis_pairs]),
            exemplar_id=request.exemplar_id, method=result.method, feature=self.transferer.input_type,
            model=self.transferer.model_name, timings_ms={k: round(v, 2) for k, v in result.timings_ms.items()})

    @handles("retrieve")
    async def retrieve(self, request: RetrieveRequest, ctx: RequestContext) -> RetrieveReply:
        from services.transfer.retrieval import agree_on_ends, confidence, part_centres, signature

        assert self.shape_index is not None and self.transferer is not None and self.worker is not None
        index, exemplars = self.shape_index, self.transferer.exemplars

        def rank() -> RetrieveReply:
            query = signature(request.points)
            ranked = index.rank(request.points, request.exclude_classes, query)
            top = agree_on_ends(request.points, query, ranked[:request.top_k], self.held_parts)
            return RetrieveReply(
                ranked=[RetrievedExemplar(exemplar_id=r.exemplar_id, object_class=r.object_class,
                                          part_names=exemplars[r.exemplar_id].part_names,
                                          human_parts=self.human_parts[r.exemplar_id], similarity=r.similarity,
                                          task=self.tasks[r.exemplar_id], part_centres=part_centres(
                                              request.points, query, r, exemplars[r.exemplar_id].part_names))
                        for r in top],
                confidence=confidence(ranked), signature="extents+d2+width-profile, best of 24 views")

        return await asyncio.get_running_loop().run_in_executor(self.worker, rank)
