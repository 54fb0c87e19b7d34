"""The dataset of optimal landings: resumable, chunked generation, loading and training pairs.

See `landing_jax.data._dataset` for the on-disk format.
"""

from ._dataset import (
    FORMAT_VERSION,
    DatasetWarning,
    chunk_path,
    export_pairs,
    generate_dataset,
    load_dataset,
    sample_dataset_x0,
    training_pairs,
)

__all__ = [
    "FORMAT_VERSION",
    "DatasetWarning",
    "chunk_path",
    "export_pairs",
    "generate_dataset",
    "load_dataset",
    "sample_dataset_x0",
    "training_pairs",
]
