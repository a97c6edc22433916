"""bouncemap's collision models in Python (docs/model.md): `Model` reads and evaluates
a model.json, `bouncemap.dustpy` puts one into a DustPy simulation, `bouncemap.plot`
draws one with matplotlib."""
from .model import FATES, OutsideModel, Model, check

__all__ = ["FATES", "Model", "OutsideModel", "check"]
__version__ = "0.1.0"
