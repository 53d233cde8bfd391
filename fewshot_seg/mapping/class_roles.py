"""The classes the mapper treats by their meaning, looked up by name in the map's ontology.

The ontology YAML (``docs/formats.md``, "Ontologies and remaps") gives the class indices;
this module holds the name of the class the mapping rules single out, so that no
mapping module writes a class index or a class name of its own.
"""

from __future__ import annotations

from fewshot_seg.core.ontology import Ontology, normalise_class_name

#: LiDAR returns of this class are reflections and are left out of the map; the class
#: comes from stereo points fitted with a plane instead.
WATER = "water"


def class_index(ontology: Ontology, role: str) -> int:
    """The index of the class named ``role`` in ``ontology``, or -1 when it has none.

    An ontology without the class disables the rule (a map of a log whose ontology has no
    water fuses every LiDAR return), which is why this is not an error as
    :meth:`~fewshot_seg.core.ontology.Ontology.index` is.
    """
    key = normalise_class_name(role)
    return ontology.classes.index(key) if key in ontology.classes else -1
