"""SkyFed above its three packages, in layers: the wiring of envs, agents and outputs
(:mod:`skyfed.wiring`), the Python API over it (:mod:`skyfed.api`, whose functions are also
``skyfed.NAME``: ``skyfed.evaluate(...)``), then what uses the API: the experiments engine
(:mod:`skyfed.experiment`), the commands (:mod:`skyfed.commands`) and the Flower app."""

API = ("make_env", "make_baseline", "make_agent", "load_policy", "evaluate", "Evaluation", "train_config", "train",
       "TrainResult", "export", "shipped_models")
__all__ = list(API)


def __getattr__(name: str):
    # Imported on first use, so that a command that needs no learner (skyfed fly) does not load torch.
    if name in API:
        from skyfed import api

        return getattr(api, name)
    raise AttributeError(f"module 'skyfed' has no attribute {name!r}")
