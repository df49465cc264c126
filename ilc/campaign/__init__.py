"""Campaign files: the YAML that sets up one learning campaign, and its resolved SI form.

The package follows the data: :mod:`.sources` reads YAML with line numbers
and merges ``extends``; :mod:`.schema` says what a file may contain (with
:mod:`.quantities` for units); :mod:`.messages` words pydantic's errors;
:mod:`.resolve` turns the raw data into the SI :mod:`.resolved` types;
:mod:`.checks` validates names against the FMU; :mod:`.docs` writes the
the key table of docs/campaign-keys.md.

Two layers, as in the rest of the workbench:

* the **raw schema** (:class:`RawCampaign` and its parts) is what a campaign
  file may say: quantities are strings with units (``77 bar``, ``55 mm/s``),
  every mapping is strict (unknown keys are refused) and every key has a
  default except ``name`` and ``trajectories``;
* the **resolved** :class:`Campaign` is what the rest of the workbench reads:
  frozen, every quantity a float in SI (m, Pa, s, 1/s for rotational speeds,
  (1/s)/m and (1/s)/Pa for the controller gains), ``extends`` chains merged,
  the mould's parameters merged into the plant's and the model's, FMU and CSV
  paths absolute and CSV references read into arrays.  A campaign run is a
  pure function of its resolved campaign: ``Campaign.model_dump(mode="json")``
  round-trips through ``Campaign.model_validate`` (a run directory stores it
  to resume; a Dask worker receives it).

Units are converted once, here, with one pint registry (:data:`UREG`).  A
bare number where a dimensioned quantity is expected is an error, because
its scale is unknown.  The ILC weights ``q_x``, ``q_p``, ``q_u`` are the
exception: they are bare numbers by definition, meant for errors in mm and
bar and a feedforward in 1/min (the paper's scaling, see :mod:`ilc.units`).

Every problem is reported at once, as ``FILE:LINE: key.path: expected ...,
found ...``.  Line numbers come from PyYAML's composed node tree: each file
is composed once, every key path is mapped to the line of its key, and when
files are merged (``extends``, overrides) each path keeps the line of the
file that defined its value.  :func:`load_campaign` raises
:class:`~ilc.errors.CampaignError` with the list; :func:`validate_campaign`
returns it and can also check the names against the FMU's
``modelDescription.xml``.
"""

from .checks import Validation, check_resolved, validate_campaign
from .docs import describe_schema
from .quantities import KINDS, UREG, QuantityProblem, quantity_to_si, show_quantity, unit_scale
from .resolve import Resolver, load_campaign
from .resolved import (Bound, Campaign, Controller, DriftDisturbance, Expectations, Final,
                       IlcSettings, IntegratorSpec, Linearisation, Mould, NoiseDisturbance, ParameterDisturbance,
                       Piecewise, PlantSpec, Roles, Segment, Staircase, Step, StoreSpec, Switch, Table,
                       Trajectories, Within)
from .schema import RawCampaign
from .sources import Loc, ProblemList, display_path, format_path, load_chain, merge_mappings, read_yaml

__all__ = [
    "load_campaign", "validate_campaign", "describe_schema",
    "Campaign", "PlantSpec", "Roles", "IntegratorSpec", "Mould", "Trajectories",
    "Piecewise", "Segment", "Staircase", "Step", "Table", "Switch", "Controller", "IlcSettings",
    "Linearisation", "StoreSpec", "ParameterDisturbance", "NoiseDisturbance", "DriftDisturbance",
    "Expectations", "Within", "Final", "Bound",
    "RawCampaign", "quantity_to_si", "unit_scale", "QuantityProblem", "KINDS", "UREG", "display_path",
    "Validation",
    # what a sweep file (ilc.sweep.spec) builds its schema on: the campaign's reading and resolving
    "Resolver", "check_resolved", "Loc", "ProblemList", "load_chain", "merge_mappings", "read_yaml", "format_path", "show_quantity",
]
