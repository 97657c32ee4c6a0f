"""The names of the models precompute loads, each a hub id or a name the loaders know, without the loaders (which
import torch), so that the settings naming them are read without importing torch."""

TINY = "tiny-random"
"""A small randomly initialised model of the same class, built from a config (models.py): for tests and smoke runs."""
TINY_OWLV2 = "tiny-random-owlv2"
"""The tiny-random detector of OWLv2's class (Grounding DINO's is `TINY`)."""

DINOV2_BASE = "facebook/dinov2-base"
GROUNDING_DINO_TINY = "IDEA-Research/grounding-dino-tiny"
MOBILENET_V2 = "mobilenet_v2-imagenet"
SAM2_BASE_PLUS = "facebook/sam2.1-hiera-base-plus"
"""SAM 2.1 Hiera base+, transformers weights; facebook/sam2.1-hiera-tiny, -small and -large are its siblings."""
