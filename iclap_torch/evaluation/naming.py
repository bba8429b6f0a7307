"""Method names used in results, tables, figures and TensorBoard tags.

Convention: a method is named ``"<family>"`` or ``"<family>/<descriptor>"``:

* ``"bow/<descriptor>"``: tactile-only Bag-of-Words (``BoWRecognizer``),
* ``"icp"``: kinesthetic-only ICP on positions (``ICPRecognizer``; it uses no
  descriptor, so it has no suffix),
* ``"iclap/<descriptor>"``: iCLAP (``ICLAPRecognizer``),

with ``<descriptor>`` one of the registered descriptor names
(``tactile_sift``, ``zernike``, ``hu``, ``raw``). Extra variants may append
more parts (``"iclap/zernike/paper"``); only the first two parts are used to
group methods into Table I.
"""

from __future__ import annotations

import re

__all__ = ["method_name", "parse_method_name", "DESCRIPTOR_TITLES", "descriptor_title", "FAMILY_TITLES", "tag_safe"]

#: Display names of the descriptors as in the paper's Table I.
DESCRIPTOR_TITLES = {
    "tactile_sift": "Tactile-SIFT",
    "zernike": "Zernike moment",
    "hu": "Hu's moment",
    "raw": "Raw moment",
}

#: Display names of the method families as in the paper's figures.
FAMILY_TITLES = {"bow": "BoW", "icp": "ICP", "iclap": "iCLAP"}


def method_name(family: str, descriptor: str | None = None) -> str:
    """``"family/descriptor"``, or ``"family"`` when ``descriptor`` is None."""
    if not isinstance(family, str) or not family or "/" in family:
        raise ValueError(f"family: expected a non-empty name without '/', got {family!r}")
    if descriptor is None:
        return family
    if not isinstance(descriptor, str) or not descriptor:
        raise ValueError(f"descriptor: expected a non-empty name, got {descriptor!r}")
    return f"{family}/{descriptor}"


def parse_method_name(name: str) -> tuple[str, str | None]:
    """``"iclap/zernike" -> ("iclap", "zernike")``, ``"icp" -> ("icp", None)``."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty method name, got {name!r}")
    parts = name.split("/")
    return parts[0], (parts[1] if len(parts) > 1 and parts[1] else None)


def descriptor_title(descriptor: str) -> str:
    """Paper-style display name of a descriptor (the name itself when unknown)."""
    return DESCRIPTOR_TITLES.get(descriptor, descriptor)


def tag_safe(name: str) -> str:
    """A file-name- and metric-safe version of a method name: ``"bow/hu" -> "bow_hu"``."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_")
