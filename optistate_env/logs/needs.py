"""What an estimator needs that a log may lack: refusals with the reason, before a replay."""

from __future__ import annotations

from typing import Any

from optistate_env.estimators import EstimatorSpec

__all__ = ["check_estimator"]


def check_estimator(spec: EstimatorSpec, meta: dict[str, Any]) -> None:
    """Refuse ``spec`` on a log of ``meta`` (an imported log's) when it needs what the log
    lacks: ``truth`` on a log without ground truth, a vision ``gru`` on a log without depth.

    Raises:
        ValueError: naming the estimator, what it needs and what the log lacks.
    """
    lacks = meta.get("lacks", {})
    if spec.name == "truth" and "ground_truth" in lacks:
        raise ValueError(
            f"estimator {spec.label!r} reads the ground truth, and this log has none "
            f"({lacks['ground_truth']})"
        )
    if spec.name == "gru" and spec.options.get("checkpoint") and "depth" in lacks:
        from optistate_env.learning.checkpoint import load_checkpoint
        from optistate_env.learning.gru import GRUConfig

        doc = load_checkpoint(spec.options["checkpoint"])
        cfg = GRUConfig.from_dict(doc["model_config"])
        if cfg.uses_vision:
            raise ValueError(
                f"estimator {spec.label!r}: GRU checkpoint {spec.options['checkpoint']} is a "
                f"vision variant (model.variant={cfg.variant!r}) and reads depth latents, and "
                f"this log has no depth ({lacks['depth']}); use a no_vision checkpoint"
            )
