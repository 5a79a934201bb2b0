"""What an FMU is, read from its archive without instantiating it: :func:`inspect_fmu`.

The checks, in order: the file is a regular file of at most :data:`MAX_FMU_BYTES`
(:func:`check_fmu_file`, which every opener goes through) and a zip archive, with a well-formed
modelDescription.xml at its root declaring FMI 1.0, 2.0 or 3.x and at least one interface
(Co-Simulation, Model Exchange or, FMI 3.0, Scheduled Execution); then the platforms it has binaries
for, whether it carries C sources, and the capability flags its FMI version defines. A failed check
raises :class:`~orchestrator.fmi.plant.PlantError` naming the file and what would be valid.
"""

from __future__ import annotations

import os
import stat
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from orchestrator.fmi.plant import PlantError

REAL_TYPES = ("Real", "Float64", "Float32")  # the floating-point variable types of FMI 1.0/2.0 and 3.0

MAX_FMU_BYTES = 2 * 1024**3  # the largest .fmu file read (2 GiB)
MAX_XML_BYTES = 256 * 1024**2  # the largest modelDescription.xml read (256 MiB, unpacked)
MAX_UNPACKED_BYTES = 8 * 1024**3  # the largest total an FMU's archive may unpack to (8 GiB)
INTERFACE_NAMES = {"cs": "Co-Simulation", "me": "Model Exchange", "se": "Scheduled Execution"}


@dataclass
class FMUInfo:
    """What an FMU is, read from its archive without instantiating it."""

    path: Path
    model_description: Any  # fmpy.model_description.ModelDescription
    fmi_version: str
    interfaces: tuple[str, ...]  # the interfaces a plant can run on: subset of ("cs", "me")
    platforms: tuple[str, ...]  # binaries/<platform> directories holding a shared library
    has_sources: bool
    flags: dict[str, dict[str, Any]] = field(default_factory=dict)  # interface -> capability flags
    declared: tuple[str, ...] = ()  # every interface declared: subset of ("cs", "me", "se")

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


# The capability flags each FMI version defines, per interface, with the standard's default (None:
# no default, shown only when declared). FMI 1.0 Co-Simulation: the attributes of
# Implementation/CoSimulation_*/Capabilities; its needsExecutionTool is CoSimulation_Tool.
_FMI2_COMMON = {
    "needsExecutionTool": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canNotUseMemoryManagementFunctions": False,
    "canGetAndSetFMUstate": False,
    "canSerializeFMUstate": False,
    "providesDirectionalDerivative": False,
}
_FMI3_COMMON = {
    "needsExecutionTool": False,
    "canBeInstantiatedOnlyOncePerProcess": False,
    "canGetAndSetFMUState": False,
    "canSerializeFMUState": False,
    "providesDirectionalDerivatives": False,
    "providesAdjointDerivatives": False,
    "providesPerElementDependencies": False,
}
CAPABILITY_FLAGS: dict[str, dict[str, dict[str, Any]]] = {
    "1": {
        "cs": {
            "needsExecutionTool": False,
            "canHandleVariableCommunicationStepSize": False,
            "canHandleEvents": False,
            "canRejectSteps": False,
            "canInterpolateInputs": False,
            "maxOutputDerivativeOrder": 0,
            "canRunAsynchronuously": False,
            "canSignalEvents": False,
            "canBeInstantiatedOnlyOncePerProcess": False,
            "canNotUseMemoryManagementFunctions": False,
        },
        "me": {"canBeInstantiatedOnlyOncePerProcess": False},
    },
    "2": {
        "cs": {
            **_FMI2_COMMON,
            "canHandleVariableCommunicationStepSize": False,
            "canInterpolateInputs": False,
            "maxOutputDerivativeOrder": 0,
            "canRunAsynchronuously": False,
        },
        "me": {**_FMI2_COMMON, "completedIntegratorStepNotNeeded": False},
    },
    "3": {
        "cs": {
            **_FMI3_COMMON,
            "canHandleVariableCommunicationStepSize": False,
            "fixedInternalStepSize": None,
            "maxOutputDerivativeOrder": 0,
            "recommendedIntermediateInputSmoothness": 0,
            "providesIntermediateUpdate": False,
            "mightReturnEarlyFromDoStep": False,
            "canReturnEarlyAfterIntermediateUpdate": False,
            "hasEventMode": False,
            "providesEvaluateDiscreteStates": False,
        },
        "me": {
            **_FMI3_COMMON,
            "needsCompletedIntegratorStep": False,
            "providesEvaluateDiscreteStates": False,
        },
        "se": dict(_FMI3_COMMON),
    },
}


def check_fmu_file(fmu: Path | str) -> Path:
    """The path of an FMU file that may be read: present, a regular file (a symlink is followed) of
    at most :data:`MAX_FMU_BYTES`. Only its status is looked at: a FIFO or a device is never opened.
    PlantError otherwise, naming the path and what it is."""
    path = Path(fmu)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise PlantError(f"{path}: FMU file not found") from None
    except OSError as e:
        raise PlantError(f"{path}: cannot be read ({e.strerror or e}); expected an .fmu file") from e
    if not stat.S_ISREG(st.st_mode):
        target = f" (a symbolic link to {os.path.realpath(path)})" if path.is_symlink() else ""
        raise PlantError(
            f"{path}: not a regular file{target} but {_file_kind(st.st_mode)}; expected an .fmu file "
            f"(a zip archive)"
        )
    if st.st_size > MAX_FMU_BYTES:
        raise PlantError(
            f"{path}: {st.st_size} bytes, more than the {_size(MAX_FMU_BYTES)} an FMU file may have"
        )
    return path


def _file_kind(mode: int) -> str:
    for test, kind in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return f"a special file (mode {oct(mode)})"


def _size(n: int) -> str:
    return f"{n / 1024**3:g} GiB" if n >= 1024**3 else f"{n / 1024**2:g} MiB"


def inspect_fmu(fmu: Path | str) -> FMUInfo:
    """Check an FMU archive and read its modelDescription, platforms and capability flags."""
    path = check_fmu_file(fmu)
    names, xml = _archive(path)
    root, version = _fmi_version(path, xml)
    md = _model_description(path, version)
    parts = (("cs", md.coSimulation), ("me", md.modelExchange), ("se", md.scheduledExecution))
    declared = tuple(i for i, part in parts if part is not None)
    if not declared:
        raise PlantError(
            f"{path}: declares none of CoSimulation, ModelExchange, ScheduledExecution; an FMU has "
            f"at least one"
        )
    platforms = set()
    for n in names:
        parts_ = n.split("/")
        if len(parts_) == 3 and parts_[0] == "binaries" and parts_[2].endswith((".so", ".dll", ".dylib")):
            platforms.add(parts_[1])
    has_sources = any(n.startswith("sources/") and n.endswith((".c", ".cpp")) for n in names)
    return FMUInfo(
        path=path,
        model_description=md,
        fmi_version=version,
        interfaces=tuple(i for i in declared if i != "se"),
        platforms=tuple(sorted(platforms)),
        has_sources=has_sources,
        flags=_capability_flags(root, version, declared),
        declared=declared,
    )


def _archive(path: Path) -> tuple[list[str], bytes]:
    """The archive's file names and its modelDescription.xml, after checking it is an FMU's zip."""
    if not zipfile.is_zipfile(path):
        raise PlantError(
            f"{path}: not a zip archive; an FMU is a zip file holding modelDescription.xml, "
            f"binaries/ and/or sources/"
        )
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        if "modelDescription.xml" not in names:
            raise PlantError(f"{path}: no modelDescription.xml at the archive's root (files: {names[:10]})")
        xml_size = zf.getinfo("modelDescription.xml").file_size
        if xml_size > MAX_XML_BYTES:
            raise PlantError(
                f"{path}: modelDescription.xml unpacks to {xml_size} bytes, more than the "
                f"{_size(MAX_XML_BYTES)} read"
            )
        total = sum(i.file_size for i in zf.infolist())
        if total > MAX_UNPACKED_BYTES:
            raise PlantError(
                f"{path}: the archive unpacks to {total} bytes, more than the {_size(MAX_UNPACKED_BYTES)} "
                f"an FMU may unpack to"
            )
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


def _capability_flags(
    root: ElementTree.Element, version: str, declared: tuple[str, ...]
) -> dict[str, dict[str, Any]]:
    """interface -> the capability flags its FMI version defines (CAPABILITY_FLAGS), as the
    modelDescription declares them or else the standard's default. Read from the XML itself: FMPy
    shares one attribute set between versions and misreports FMI 1.0's."""
    major = version[0]
    tags = {"cs": "CoSimulation", "me": "ModelExchange", "se": "ScheduledExecution"}
    flags: dict[str, dict[str, Any]] = {}
    for iface in declared:
        defined = CAPABILITY_FLAGS[major][iface]
        if major == "1":
            attrib = _fmi1_attributes(root, iface)
        else:
            el = root.find(tags[iface])
            attrib = dict(el.attrib) if el is not None else {}
        values = {k: _flag_value(attrib[k]) if k in attrib else v for k, v in defined.items()}
        flags[iface] = {k: v for k, v in values.items() if v is not None}
    return flags


def _fmi1_attributes(root: ElementTree.Element, iface: str) -> dict[str, str]:
    """FMI 1.0: the Capabilities attributes (CS; needsExecutionTool from CoSimulation_Tool), and the
    once-per-process flag wherever the XML declares it (MWORKS puts it outside Capabilities for ME)."""
    attrib: dict[str, str] = {}
    if iface == "cs":
        for el in root.iter("Capabilities"):
            attrib.update(el.attrib)
        attrib["needsExecutionTool"] = str(root.find("Implementation/CoSimulation_Tool") is not None)
    once = any(
        el.attrib.get("canBeInstantiatedOnlyOncePerProcess", "false").lower() == "true" for el in root.iter()
    )
    attrib["canBeInstantiatedOnlyOncePerProcess"] = str(once)
    return attrib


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
