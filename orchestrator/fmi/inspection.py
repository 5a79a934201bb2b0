"""What an FMU is, read from its archive without instantiating it: :func:`inspect_fmu`.

The checks, in order: the file is present and a zip archive, with a well-formed modelDescription.xml
at its root declaring FMI 1.0, 2.0 or 3.x and at least one of Co-Simulation and Model Exchange; then
the platforms it has binaries for, whether it carries C sources, and its capability flags. A failed
check raises :class:`~orchestrator.fmi.plant.PlantError` naming the file and what would be valid.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from orchestrator.fmi.plant import PlantError

REAL_TYPES = ("Real", "Float64", "Float32")  # the floating-point variable types of FMI 1.0/2.0 and 3.0


@dataclass
class FMUInfo:
    """What an FMU is, read from its archive without instantiating it."""

    path: Path
    model_description: Any  # fmpy.model_description.ModelDescription
    fmi_version: str
    interfaces: tuple[str, ...]  # subset of ("cs", "me")
    platforms: tuple[str, ...]  # binaries/<platform> directories holding a shared library
    has_sources: bool
    flags: dict[str, dict[str, Any]] = field(default_factory=dict)  # interface -> capability flags

    @property
    def binary_platform(self) -> str:
        """The binaries/ directory name this machine needs for this FMI version."""
        return host_platform(self.fmi_version)

    @property
    def has_binary(self) -> bool:
        return self.binary_platform in self.platforms

    def only_once_per_process(self, interface: str) -> bool:
        return bool(self.flags.get(interface, {}).get("canBeInstantiatedOnlyOncePerProcess", False))


def host_platform(fmi_version: str) -> str:
    """The binaries/ directory name of this machine for an FMI version (e.g. linux64, x86_64-linux)."""
    import fmpy  # fmpy loads its C helpers: imported when an FMU is looked at, not with this module

    return fmpy.platform_tuple if fmi_version.startswith("3") else fmpy.platform


CAPABILITY_FLAGS = (
    "canBeInstantiatedOnlyOncePerProcess",
    "canHandleVariableCommunicationStepSize",
    "fixedInternalStepSize",
    "canGetAndSetFMUstate",
    "canGetAndSetFMUState",
    "canSerializeFMUstate",
    "canSerializeFMUState",
    "providesDirectionalDerivative",
    "providesDirectionalDerivatives",
    "needsCompletedIntegratorStep",
    "needsExecutionTool",
    "canInterpolateInputs",
    "maxOutputDerivativeOrder",
    "canNotUseMemoryManagementFunctions",
    "providesAdjointDerivatives",
    "hasEventMode",
    "canRunAsynchronuously",
)


def inspect_fmu(fmu: Path | str) -> FMUInfo:
    """Check an FMU archive and read its modelDescription, platforms and capability flags."""
    path = Path(fmu)
    names, xml = _archive(path)
    root, version = _fmi_version(path, xml)
    md = _model_description(path, version)
    interfaces = tuple(
        i for i, part in (("cs", md.coSimulation), ("me", md.modelExchange)) if part is not None
    )
    if not interfaces:
        raise PlantError(
            f"{path}: declares neither CoSimulation nor ModelExchange; valid plant FMUs have one"
        )
    platforms = set()
    for n in names:
        parts = n.split("/")
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].endswith((".so", ".dll", ".dylib")):
            platforms.add(parts[1])
    has_sources = any(n.startswith("sources/") and n.endswith((".c", ".cpp")) for n in names)
    return FMUInfo(
        path=path,
        model_description=md,
        fmi_version=version,
        interfaces=interfaces,
        platforms=tuple(sorted(platforms)),
        has_sources=has_sources,
        flags=_capability_flags(md, root, version),
    )


def _archive(path: Path) -> tuple[list[str], bytes]:
    """The archive's file names and its modelDescription.xml, after checking it is an FMU's zip."""
    if not path.exists():
        raise PlantError(f"{path}: FMU file not found")
    if path.is_dir():
        raise PlantError(f"{path}: is a directory; expected an .fmu file (a zip archive)")
    if not zipfile.is_zipfile(path):
        raise PlantError(
            f"{path}: not a zip archive; an FMU is a zip file holding modelDescription.xml, "
            f"binaries/ and/or sources/"
        )
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        if "modelDescription.xml" not in names:
            raise PlantError(f"{path}: no modelDescription.xml at the archive's root (files: {names[:10]})")
        return names, zf.read("modelDescription.xml")


def _fmi_version(path: Path, xml: bytes) -> tuple[ElementTree.Element, str]:
    """The parsed modelDescription.xml and its fmiVersion (1.0, 2.0 or 3.x)."""
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as e:
        raise PlantError(f"{path}: malformed modelDescription.xml: {e}") from e
    if root.tag != "fmiModelDescription" or "fmiVersion" not in root.attrib:
        raise PlantError(
            f"{path}: modelDescription.xml root is <{root.tag}> without fmiVersion; expected "
            f'<fmiModelDescription fmiVersion="1.0|2.0|3.0">'
        )
    version = root.attrib["fmiVersion"]
    if not (version in ("1.0", "2.0") or version.startswith("3.")):
        raise PlantError(f"{path}: fmiVersion {version!r} is not supported; valid: 1.0, 2.0, 3.0")
    return root, version


def _model_description(path: Path, version: str) -> Any:
    """FMPy's reading of the modelDescription (not validated against the schema)."""
    from fmpy import read_model_description  # fmpy: imported when an FMU is looked at

    try:
        return read_model_description(str(path), validate=False)
    except Exception as e:  # FMPy raises plain Exceptions, lxml errors, KeyErrors...
        raise PlantError(f"{path}: malformed modelDescription.xml (FMI {version}): {e}") from e


def _capability_flags(md: Any, root: ElementTree.Element, version: str) -> dict[str, dict[str, Any]]:
    """interface ("cs", "me") -> the capability flags it declares (CAPABILITY_FLAGS)."""
    flags: dict[str, dict[str, Any]] = {}
    for iface, part in (("cs", md.coSimulation), ("me", md.modelExchange)):
        if part is None:
            continue
        flags[iface] = {
            k: _flag_value(getattr(part, k)) for k in CAPABILITY_FLAGS if getattr(part, k, None) is not None
        }
    if version == "1.0":
        # FMPy misreports FMI 1.0 capabilities (canBeInstantiatedOnlyOncePerProcess and
        # canHandleVariableCommunicationStepSize come back false): read them from the XML
        # (CS: Implementation/CoSimulation_*/Capabilities; the once-per-process flag anywhere for ME).
        caps: dict[str, Any] = {}
        for el in root.iter():
            if el.tag == "Capabilities":
                caps.update({k: _flag_value(v) for k, v in el.attrib.items()})
        once = any(
            el.attrib.get("canBeInstantiatedOnlyOncePerProcess", "false").lower() == "true"
            for el in root.iter()
        )
        for iface in flags:
            if iface == "cs":
                flags[iface].update(caps)
            flags[iface]["canBeInstantiatedOnlyOncePerProcess"] = once
    return flags


def _flag_value(v: Any) -> Any:
    """FMPy returns some attributes as strings (fixedInternalStepSize): numbers become numbers."""
    if isinstance(v, str):
        low = v.strip().lower()
        if low in ("true", "false"):
            return low == "true"
        try:
            return float(v) if any(c in v for c in ".eE") else int(v)
        except ValueError:
            return v
    return v
