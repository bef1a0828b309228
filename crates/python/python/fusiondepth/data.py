"""FusionDepth's stage-1 training samples for PyTorch, built in Rust.

``KittiTriplets(root, split)`` is a map-style dataset (``len`` and integer indexing) whose items
are dicts with the keys the official FusionDepth/monodepth2 trainer reads, so it can replace the
official ``KITTIRAWDataset`` in a ``torch.utils.data.DataLoader``. torch is not imported here:
the default collate function turns the numpy arrays into tensors.
"""

from ._native import KittiTriplets

__all__ = ["KittiTriplets"]
