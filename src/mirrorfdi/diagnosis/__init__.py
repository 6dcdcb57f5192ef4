"""Diagnosis for any model: the case file that describes a user's system (`load_case`) and,
from it, what the generic commands run (`nominal_run`)."""

from ._case import Case as Case
from ._case import CaseError as CaseError
from ._case import load_case as load_case
from ._case import nominal_run as nominal_run
