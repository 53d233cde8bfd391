"""Class indices by name: the one way code outside the ontology YAML names a class.

Code never writes a class index as a literal (``OBSTACLE = 3``): it asks the ontology for
the index of a class name, so that the YAML under ``configs/ontologies/`` stays the only
place that orders the classes (see ``docs/formats.md``, "Ontologies and remaps"), and a
missing class is an error naming the ontology file instead of a silently wrong index.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from fewshot_seg.core.ontology import Ontology, load_ontology, normalise_class_name

OntologyLike = Ontology | str | os.PathLike[str]
"""An :class:`Ontology`, or the name or YAML path :func:`load_ontology` reads."""


def _ontology(ontology: OntologyLike) -> Ontology:
    return ontology if isinstance(ontology, Ontology) else load_ontology(ontology)


def class_index(ontology: OntologyLike, name: str) -> int:
    """Index of the class ``name`` in ``ontology``: its position, the value models predict.

    Args:
        ontology: the ontology, or its name / YAML path.
        name: a class name, normalised as the YAML's names are ("Dry Vegetation" finds
            ``dry_vegetation``).

    Returns:
        The class index, 0..C-1.

    Raises:
        FewshotError: the ontology has no such class (the error names the ontology's file
            and lists its classes).
    """
    return _ontology(ontology).index(name)


def class_index_or_absent(ontology: OntologyLike, name: str) -> int:
    """Index of the class ``name`` in ``ontology``, or -1 when the ontology has none.

    For a rule that an ontology may leave out (a map of a log whose ontology has no water
    fuses every LiDAR return), where :func:`class_index` would be an error. -1 is what the
    compiled map kernels take for "no such class".
    """
    onto = _ontology(ontology)
    key = normalise_class_name(name)
    return onto.classes.index(key) if key in onto.classes else -1


def class_indices(ontology: OntologyLike, names: Iterable[str]) -> tuple[int, ...]:
    """Indices of several classes of one ontology, in the order of ``names``.

    Args:
        ontology: the ontology, or its name / YAML path (read once).
        names: class names.

    Returns:
        One index per name.

    Raises:
        FewshotError: some name is no class of the ontology.
    """
    resolved = _ontology(ontology)
    return tuple(resolved.index(name) for name in names)


def label_values(ontology: OntologyLike, names: Iterable[str]) -> tuple[int, ...]:
    """Values that label files store for these classes (the YAML's ``id`` of each class).

    For the project's own ontologies the value is the class index; for the raw ontologies of
    source datasets (YCOR's palette, RELLIS' ids) it is that dataset's id.

    Args:
        ontology: the ontology, or its name / YAML path (read once).
        names: class names.

    Returns:
        One raw label value per name.

    Raises:
        FewshotError: some name is no class of the ontology.
    """
    resolved = _ontology(ontology)
    return tuple(int(resolved.ids[resolved.index(name)]) for name in names)
