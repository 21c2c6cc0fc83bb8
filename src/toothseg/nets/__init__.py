"""Face classifiers (Sec. 4.3): TGCNN (teeth vs gingiva) and TTCNN (tooth types 1–8) with the
Table 1 architecture, the Table 3 variants, their training and the bundled trained model.

``load_model()`` loads the bundled model; ``predict_proba(model, mesh, feats)`` gives the
per-face probabilities of both networks for label optimisation (Sec. 4.4). The names are
imported on first use, so that inference with an MLP model never imports torch
(:mod:`.inference`).
"""

from importlib import import_module

_SOURCES = {
    "TableOneCNN": "models", "MLP": "models", "build_net": "models", "class_probabilities": "models",
    "NetBundle": "predict", "default_model_dir": "predict", "load_model": "predict", "predict_proba": "predict",
    "save_model": "predict", "teeth_type_probabilities": "predict", "TASKS": "tasks", "Task": "tasks",
    "FaceSet": "train", "Trainer": "train",
}

__all__ = list(_SOURCES)


def __getattr__(name: str) -> object:
    if name not in _SOURCES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f".{_SOURCES[name]}", __name__), name)
