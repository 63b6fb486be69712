"""Starting or joining Ray for the rollout pool, sized for small machines.

docs/design.md#grpo: a local Ray instance starts by itself; ``ray.address=...`` joins a
cluster. What was measured on a 2-core box decides the defaults: the dashboard is
off (with it, 20 processes and 670 MB; without, about 450 MB and no leftover children
after shutdown), the object store is a fraction of RAM instead of Ray's 30 %, and Ray's
files go under ``temp_dir`` when set instead of /tmp/ray. Ray 2.61 cannot be confined to
the loopback interface: ``ray.init`` turns ``_node_ip_address="127.0.0.1"`` into the
machine's routable address (``services.resolve_ip_for_localhost``) and its gRPC servers
listen on all interfaces (measured with ``ss -ltn``), so run it on a trusted network. ``timeout_s`` is the
bound the pool puts on every ``ray.get``: a hung actor must never hang the learner.

:func:`start_ray` returns a :class:`RaySession`; :meth:`RaySession.close` shuts Ray
down only when this process started it (a driver that joined a cluster, or found Ray
already initialised by its caller, leaves it running).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geomjax.config import check_fields, config_from_mapping, setting
from geomjax.errors import UserError

MIN_OBJECT_STORE = 80 * 1024 * 1024  # Ray refuses less than 75 MiB


class RayConfigError(UserError):
    """A ``ray.*`` setting is unusable, or Ray could not start / connect."""


@dataclass(frozen=True)
class RayConfig:
    """Ray for the rollout workers (rollout_workers/ray_session.py), the ``ray`` group."""

    address: str | None = setting(None,
                                  "null: start a local instance in this process | auto: the "
                                  "cluster on this machine | host:port or ray://host:port")
    num_cpus: int | None = setting(None,
                                   "CPUs the local instance offers; null: the machine's count")
    object_store_fraction: float = setting(0.1,
                                           "local object store as a fraction of RAM (Ray's own "
                                           "default is 0.3)")
    object_store_mb: int | None = setting(None,
                                          "local object store in MiB (wins over the fraction; >= "
                                          "80)")
    temp_dir: str | None = setting(None,
                                   "absolute folder for Ray's session files (keep it short: socket"
                                   " paths); null: /tmp/ray")
    namespace: str = setting("narrowpass", "Ray namespace of the actors")
    timeout_s: float = setting(600.0,
                               "bound on a worker's sync or rollout call; a worker past it counts "
                               "as hung and is replaced")
    start_timeout_s: float = setting(600.0,
                                     "bound on a worker's start (loading the model takes longer "
                                     "than a step)")
    log_to_driver: bool = setting(True, "forward the workers' stdout / stderr to this process")

    def __post_init__(self) -> None:
        checks = [
            (self.num_cpus is None or self.num_cpus >= 1, "num_cpus", "null or >= 1"),
            (0 < self.object_store_fraction < 1, "object_store_fraction", "must be in (0, 1)"),
            (self.object_store_mb is None or self.object_store_mb >= 80, "object_store_mb",
             "null or >= 80 (Ray's minimum is 75 MiB)"),
            (self.temp_dir is None or os.path.isabs(os.path.expanduser(self.temp_dir)), "temp_dir",
             "must be an absolute path"),
            (self.timeout_s > 0, "timeout_s", "must be > 0"),
            (self.start_timeout_s > 0, "start_timeout_s", "must be > 0"),
            (bool(self.namespace), "namespace", "must not be empty"),
        ]
        check_fields(self, "ray", checks, RayConfigError)

    @classmethod
    def from_cfg(cls, cfg: Mapping[str, Any] | None) -> RayConfig:
        return config_from_mapping(cls, cfg, "ray", RayConfigError)

    def object_store_bytes(self) -> int:
        """The local object store size: ``object_store_mb`` or the fraction of RAM."""
        if self.object_store_mb is not None:
            return int(self.object_store_mb) * 1024 * 1024
        return max(MIN_OBJECT_STORE, int(total_memory() * self.object_store_fraction))


def total_memory() -> int:
    """Physical RAM in bytes (psutil when present, else sysconf)."""
    try:
        import psutil

        return int(psutil.virtual_memory().total)
    except ImportError:  # pragma: no cover - psutil is in the stack
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


@dataclass
class RaySession:
    """A connection to Ray; ``owned`` when this process started the instance."""

    cfg: RayConfig
    owned: bool
    address: str | None = None

    def close(self) -> None:
        """Shut Ray down if this session started it; joining sessions just disconnect."""
        import ray

        if self.owned and ray.is_initialized():
            ray.shutdown()
        self.owned = False

    def __enter__(self) -> RaySession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_ray(cfg: RayConfig | Mapping[str, Any] | None = None) -> RaySession:
    """Start a local Ray (``ray.address`` null) or join one; see the module docstring.

    If Ray is already initialised in this process (a caller did it), that connection is
    used and left alone on close.
    """
    import ray

    cfg = RayConfig.from_cfg(cfg)
    if ray.is_initialized():
        return RaySession(cfg=cfg, owned=False, address=_gcs_address())
    common: dict[str, Any] = dict(namespace=cfg.namespace, log_to_driver=cfg.log_to_driver,
                                  include_dashboard=False, configure_logging=True)
    try:
        if cfg.address is None:
            temp_dir = None
            if cfg.temp_dir:
                temp_dir = str(Path(os.path.expanduser(cfg.temp_dir)))
                Path(temp_dir).mkdir(parents=True, exist_ok=True)
            # address="local": a fresh instance even where RAY_ADDRESS is set (inside a
            # `ray job`) or a ray_current_cluster file exists, which would otherwise make
            # ray.init join that cluster and refuse num_cpus.
            ray.init(address="local", num_cpus=cfg.num_cpus or os.cpu_count() or 1,
                     object_store_memory=cfg.object_store_bytes(), _temp_dir=temp_dir, **common)
            return RaySession(cfg=cfg, owned=True, address=_gcs_address())
        common.pop("include_dashboard")  # a joining driver does not start one anyway
        ray.init(address=cfg.address, **common)
        return RaySession(cfg=cfg, owned=False, address=cfg.address)
    except (ConnectionError, RuntimeError, ValueError, OSError) as err:
        where = "start a local Ray instance" if cfg.address is None else f"join Ray at {cfg.address}"
        raise RayConfigError(f"ray.address={cfg.address}: cannot {where}: "
                             f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from None


def _gcs_address() -> str | None:
    try:
        import ray

        return ray.get_runtime_context().gcs_address
    except Exception:  # noqa: BLE001 - informational only
        return None


__all__ = ["RayConfig", "RayConfigError", "RaySession", "start_ray", "total_memory"]
