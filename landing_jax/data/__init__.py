"""The dataset of optimal landings: resumable, chunked generation, loading and training pairs.

See `landing_jax.data._format` for the on-disk format.
"""

from ._format import FORMAT_VERSION, DatasetWarning, chunk_path
from ._generate import generate_dataset, sample_dataset_x0
from ._lock import DatasetLockedError
from ._pairs import export_pairs, load_dataset, training_pairs

__all__ = [
    "FORMAT_VERSION",
    "DatasetLockedError",
    "DatasetWarning",
    "chunk_path",
    "export_pairs",
    "generate_dataset",
    "load_dataset",
    "sample_dataset_x0",
    "training_pairs",
]
