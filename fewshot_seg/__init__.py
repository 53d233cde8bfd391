"""fewshot-seg: few-shot semantic learning and range-fused 3D semantic mapping off road.

Implements the system of Atha et al., "Few-shot Semantic Learning for Robust Multi-Biome 3D
Semantic Mapping in Off-Road Environments" (JPL). Importing this package is cheap: heavy
dependencies (torch, timm, cv2) are imported by the modules that need them.
"""

from fewshot_seg.core.errors import FewshotError

__version__ = "0.1.0"
__all__ = ["FewshotError", "__version__"]
