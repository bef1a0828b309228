//! FusionDepth stage-1 self-supervised training: data pipeline, view synthesis, losses, trainer.
