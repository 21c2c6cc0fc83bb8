"""Face classifiers (Sec. 4.3): TGCNN (teeth vs gingiva) and TTCNN (tooth types 1–8) with the
Table 1 architecture, the Table 3 variants, their training and the bundled trained model.

``load_model()`` loads the bundled model; ``predict_proba(model, mesh, feats)`` gives the
per-face probabilities of both networks for label optimisation (Sec. 4.4).
"""

from .models import MLP, TableOneCNN, build_net, class_probabilities
from .predict import NetBundle, default_model_dir, load_model, predict_proba, save_model, teeth_type_probabilities
from .tasks import TASKS, Task
from .train import FaceSet, Trainer

__all__ = [
    "TableOneCNN", "MLP", "build_net", "class_probabilities", "NetBundle", "default_model_dir",
    "load_model", "save_model", "predict_proba", "teeth_type_probabilities", "TASKS", "Task",
    "FaceSet", "Trainer",
]
