"""ilc inspect: what an FMU offers and the guessed plant: block."""

import yaml
from click.testing import CliRunner

from ilc.cli import cli
from ilc.plant.inspection import guess_roles, plant_block, summarise
from tests.fmus.vendor.fixtures import vendor_fmus  # noqa: F401


def test_vendor_port_roles_and_capabilities(vendor_fmus):  # noqa: F811
    s = summarise(vendor_fmus.injection())
    me = s.interface("ModelExchange")
    assert (s.fmi_version, s.n_states, s.n_event_indicators) == ("2.0", 6, 0)
    assert me.get_set_state and not me.directional_derivatives
    roles = guess_roles(s)
    assert {r: v.name for r, v in roles.items()} == {"u": "nCmd", "x": "sRam", "p": "pHyd"}
    block = yaml.safe_load(plant_block(s))["plant"]  # it must paste: valid YAML
    assert block["roles"] == {"u": "nCmd", "x": "sRam", "p": "pHyd"}
    assert "Zone.T[2]" in block["record"]


def test_cs_without_state_points_to_model(vendor_fmus):  # noqa: F811
    s = summarise(vendor_fmus.injection("cs-nostate"))
    assert s.interface("ModelExchange") is None and not s.interface("CoSimulation").get_set_state
    assert "model-exchange FMU for the linearisation under model:" in plant_block(s)


def test_array_shapes_and_cli(vendor_fmus):  # noqa: F811
    res = CliRunner().invoke(cli, ["inspect", str(vendor_fmus.array3())])
    assert res.exit_code == 0, res.output
    assert "u [3]" in res.output and "y [2]" in res.output and "FMI 3.0" in res.output
    assert "u: 'u[1]'" in res.output


def test_missing_file_is_one_red_line(tmp_path):
    res = CliRunner().invoke(cli, ["inspect", str(tmp_path / "nope.fmu")])
    assert res.exit_code == 1 and "no such FMU file" in res.output
