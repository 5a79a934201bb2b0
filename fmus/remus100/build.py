"""Build the REMUS-100-class FMU from ``remus100.py`` with pythonfmu (FMI 2.0 Co-Simulation).

``build_remus100(out_dir)`` runs pythonfmu's builder (the same one as ``pythonfmu build -f
remus100.py``), then completes its modelDescription.xml, which pythonfmu 0.7.0 leaves without
``ModelStructure/InitialUnknowns`` (FMPy's validate_fmu reports it; the FMI 2.0 standard requires
the outputs whose ``initial`` is calculated to be listed there), declares the units (pythonfmu has no
unit attribute: the model ends each description with "[unit]"), and makes the archive reproducible: the
guid is derived from the model source (uuid5 of its SHA-256) and the generation date is dropped, so
a rebuild from the same source gives the same modelDescription and the cache can tell a stale FMU.

The FMU runs its Python model in the interpreter that loads it: pythonfmu's binary embeds Python
and imports the model from the FMU's ``resources/`` (pythonfmu itself is embedded there too).
"""

from __future__ import annotations

import hashlib
import logging
import re
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

logger = logging.getLogger(__name__)

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "remus100.py"
MAP = HERE / "remus100.map.toml"
FMU_NAME = "remus100.fmu"
_UNIT = re.compile(r"\[([^\]]+)\]\s*$")


def source_guid() -> str:
    """The guid the FMU built from the current ``remus100.py`` carries (uuid5 of its SHA-256)."""
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()
    return "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"auv-cosim:remus100:{digest}")) + "}"


def fmu_guid(fmu: Path) -> str | None:
    """The guid in an FMU's modelDescription.xml, or None when the file is not a readable FMU."""
    try:
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None
    return root.get("guid")


def _complete_model_description(xml_bytes: bytes, guid: str) -> bytes:
    root = ET.fromstring(xml_bytes)
    root.set("guid", guid)
    root.attrib.pop("generationDateAndTime", None)
    variables = root.find("ModelVariables")
    structure = root.find("ModelStructure")
    if variables is None or structure is None:
        raise RuntimeError("pythonfmu wrote a modelDescription.xml without ModelVariables/ModelStructure")
    # units: the model writes them at the end of each description, "... [deg/s]"
    units: list[str] = []
    for sv in variables.findall("ScalarVariable"):
        found = _UNIT.search(sv.get("description", ""))
        real = sv.find("Real")
        if found and real is not None:
            real.set("unit", found.group(1))
            if found.group(1) not in units:
                units.append(found.group(1))
    if units and root.find("UnitDefinitions") is None:
        definitions = ET.Element("UnitDefinitions")
        for name in units:
            ET.SubElement(definitions, "Unit", name=name)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
    if structure.find("InitialUnknowns") is None:
        initial = ET.SubElement(structure, "InitialUnknowns")
        for index, sv in enumerate(variables.findall("ScalarVariable"), start=1):
            calculated = sv.get("initial", "calculated") in ("calculated", "approx")
            if sv.get("causality") == "output" and calculated:
                ET.SubElement(initial, "Unknown", index=str(index))
    ET.indent(root, space="  ")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def build_remus100(out_dir: Path, *, force: bool = False) -> Path:
    """Build ``out_dir/remus100.fmu`` unless an FMU built from the current source is already there."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / FMU_NAME
    guid = source_guid()
    if not force and target.exists() and fmu_guid(target) == guid:
        logger.debug("%s is up to date (guid %s)", target, guid)
        return target
    from pythonfmu import FmuBuilder  # pythonfmu: loaded only when the FMU is (re)built

    logger.info("building %s from %s with pythonfmu", target, SOURCE.name)
    with tempfile.TemporaryDirectory(prefix="remus100_build_") as tmp:
        raw = Path(FmuBuilder.build_FMU(SOURCE, dest=Path(tmp)))
        partial = out_dir / (FMU_NAME + ".partial")
        with zipfile.ZipFile(raw) as src, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in sorted(src.infolist(), key=lambda i: i.filename):
                data = src.read(info.filename)
                if info.filename == "modelDescription.xml":
                    data = _complete_model_description(data, guid)
                fixed = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
                fixed.external_attr = 0o644 << 16
                dst.writestr(fixed, data, zipfile.ZIP_DEFLATED)
        partial.replace(target)
    return target


def main() -> int:
    """Build into the current directory (``python -m fmus.remus100.build``)."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    print(build_remus100(Path.cwd(), force=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
