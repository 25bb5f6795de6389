"""Learning to Move with Affordance Maps, as a data pipeline.

The repository's folders are installed under this namespace:
``l2m.sim`` (``sim/``), ``l2m.datasets`` (``datasets/``), ``l2m.models``
(``models/``) and ``l2m.pipeline`` (``pipeline/``).
"""

__version__ = "0.1.0"
