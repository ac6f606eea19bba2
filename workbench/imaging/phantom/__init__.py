"""Synthetic head-and-neck MRI cohort: a procedural oropharynx rendered as T2-weighted MRI.

Public API: :func:`generate_subject` -> :class:`PhantomSubject`, :func:`write_cohort`, :func:`load_cohort`
-> list of :class:`CohortEntry`, :func:`sample_parameters`. Lengths in mm, world frame RAS+.
"""

from workbench.imaging.phantom.cohort import CohortEntry, cohort_entry, load_cohort, write_cohort
from workbench.imaging.phantom.params import SubjectParameters, sample_parameters
from workbench.imaging.phantom.subject import PhantomSubject, generate_subject

__all__ = [
    "CohortEntry",
    "cohort_entry",
    "load_cohort",
    "write_cohort",
    "PhantomSubject",
    "SubjectParameters",
    "generate_subject",
    "sample_parameters",
]
