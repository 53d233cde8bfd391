"""Export label names -> ontology class indices (or 255), with an optional ``--label-map``.

A name matches an ontology class after lower-casing and turning spaces and hyphens into
underscores (``fewshot_seg.core.ontology.normalise_class_name``): "High Vegetation" is
``high_vegetation``. Any other name must be mapped by the label-map YAML, a flat mapping
``export name: ontology class | ignore``:

```yaml
Rock: obstacle
Puddle: water
Person: ignore      # painted as unlabelled (255)
```
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import pydantic

from fewshot_seg.core.configs import read_yaml_mapping
from fewshot_seg.core.errors import FewshotError
from fewshot_seg.core.ontology import IGNORE_INDEX, Ontology, normalise_class_name
from fewshot_seg.core.schema import validate

IGNORE_NAME = "ignore"


class LabelMapYaml(pydantic.RootModel[dict[str, str]]):
    """The ``--label-map`` YAML: export name -> ontology class name or ``ignore``.

    A number on either side (``3: obstacle``, a class named ``2``) is read as its text.
    """

    model_config = pydantic.ConfigDict(frozen=True, coerce_numbers_to_str=True)


@dataclass(frozen=True)
class ClassMap:
    """Resolves export label names to class indices of one ontology.

    Attributes:
        ontology: the target ontology.
        label_map: normalised export name -> normalised ontology class name or ``ignore``.
        source: where ``label_map`` came from (named in errors).
    """

    ontology: Ontology
    label_map: dict[str, str] = field(default_factory=dict)
    source: str = ""

    def index(self, name: str, where: str | os.PathLike[str]) -> int:
        """Class index (0..C-1) of an export label, 255 for ``ignore``.

        Raises:
            FewshotError: naming ``where`` (the export file) and the label, when the name is
                neither an ontology class nor in the label map.
        """
        key = normalise_class_name(name)
        target = self.label_map.get(key, key)
        if target == IGNORE_NAME:
            return IGNORE_INDEX
        try:
            return self.ontology.classes.index(target)
        except ValueError:
            hint = f" and not in {self.source}" if self.source else " (map it with --label-map)"
            raise FewshotError(
                where,
                f"label {name!r} is no class of {self.ontology.name} "
                f"({', '.join(self.ontology.classes)}){hint}",
            ) from None


def load_class_map(ontology: Ontology, label_map: str | os.PathLike[str] | None = None) -> ClassMap:
    """A :class:`ClassMap` for ``ontology``, with the label-map YAML if one is given.

    Raises:
        FewshotError: the YAML is not a flat mapping, or maps to a name that is neither an
            ontology class nor ``ignore``.
    """
    if label_map is None:
        return ClassMap(ontology)
    data = validate(LabelMapYaml, read_yaml_mapping(label_map), label_map, kind="label map")
    mapping: dict[str, str] = {}
    for source_name, target_name in data.root.items():
        target = normalise_class_name(target_name)
        if target != IGNORE_NAME and target not in ontology.classes:
            raise FewshotError(
                label_map,
                f"{source_name!r} maps to {target_name!r}, which is no class of "
                f"{ontology.name} ({', '.join(ontology.classes)}) nor 'ignore'",
            )
        mapping[normalise_class_name(str(source_name))] = target
    return ClassMap(ontology, mapping, f"--label-map {label_map}")
