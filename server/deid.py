"""Identifying DICOM attributes: names of fields that must never reach sessions, logs or exports.

The list follows the attributes of the DICOM basic de-identification profile (PS3.15 Annex E) that a
session or metadata dictionary might plausibly carry: patient, physician, operator, institution and
device identity, dates and times of the study, and instance UIDs. Matching ignores case, ``_``, ``-``,
spaces, and also accepts the tag numbers (``00100010``, ``(0010,0010)``, ``0010|0010``).
"""

from __future__ import annotations

import re
from typing import Any

IDENTIFYING_KEYWORDS: dict[str, str] = {
    "PatientName": "00100010", "PatientID": "00100020", "IssuerOfPatientID": "00100021",
    "PatientBirthDate": "00100030", "PatientBirthTime": "00100032", "PatientSex": "00100040",
    "OtherPatientIDs": "00101000", "OtherPatientNames": "00101001", "PatientBirthName": "00101005",
    "PatientAge": "00101010", "PatientSize": "00101020", "PatientWeight": "00101030",
    "PatientAddress": "00101040", "PatientMotherBirthName": "00101060", "MilitaryRank": "00101080",
    "MedicalRecordLocator": "00101090", "PatientTelephoneNumbers": "00102154", "EthnicGroup": "00102160",
    "Occupation": "00102180", "AdditionalPatientHistory": "001021B0", "PatientComments": "00104000",
    "ResponsiblePerson": "00102297", "PatientInsurancePlanCodeSequence": "00100050",
    "InstitutionName": "00080080", "InstitutionAddress": "00080081", "InstitutionalDepartmentName": "00081040",
    "ReferringPhysicianName": "00080090", "ReferringPhysicianAddress": "00080092",
    "ReferringPhysicianTelephoneNumbers": "00080094", "PhysiciansOfRecord": "00081048",
    "PerformingPhysicianName": "00081050", "NameOfPhysiciansReadingStudy": "00081060",
    "OperatorsName": "00081070", "RequestingPhysician": "00321032", "ScheduledPerformingPhysicianName": "00400006",
    "StationName": "00081010", "DeviceSerialNumber": "00181000", "AccessionNumber": "00080050",
    "StudyID": "00200010", "StudyDate": "00080020", "SeriesDate": "00080021", "AcquisitionDate": "00080022",
    "ContentDate": "00080023", "StudyTime": "00080030", "SeriesTime": "00080031", "AcquisitionTime": "00080032",
    "ContentTime": "00080033", "AcquisitionDateTime": "0008002A", "InstanceCreationDate": "00080012",
    "StudyInstanceUID": "0020000D", "SeriesInstanceUID": "0020000E", "SOPInstanceUID": "00080018",
    "FrameOfReferenceUID": "00200052", "MediaStorageSOPInstanceUID": "00020003", "StudyDescription": "00081030",
    "RequestAttributesSequence": "00400275", "PerformedProcedureStepID": "00400253",
    "PerformedProcedureStepStartDate": "00400244", "ScheduledProcedureStepID": "00400009",
}

_NORMALISE = re.compile(r"[\s_\-\(\),|.]")
_IDENTIFYING = {k.lower() for k in IDENTIFYING_KEYWORDS} | {t.lower() for t in IDENTIFYING_KEYWORDS.values()}
#: snake_case forms such as ``patient_name`` normalise to the same key as ``PatientName``.


def is_identifying(key: str) -> bool:
    """True if a dictionary key names an identifying DICOM attribute."""
    return _NORMALISE.sub("", str(key)).lower() in _IDENTIFYING


def scrub(value: Any, path: str = "") -> tuple[Any, list[str]]:
    """A copy of a JSON-like value with every identifying key removed, and the removed key paths.

    Only the paths are returned (``"inputs.image.PatientName"``), never the removed values.
    """
    removed: list[str] = []
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            p = f"{path}.{k}" if path else str(k)
            if is_identifying(k):
                removed.append(p)
                continue
            out[k], sub = scrub(v, p)
            removed += sub
        return out, removed
    if isinstance(value, list):
        items = []
        for i, v in enumerate(value):
            clean, sub = scrub(v, f"{path}[{i}]")
            items.append(clean)
            removed += sub
        return items, removed
    return value, removed
