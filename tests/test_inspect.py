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


def test_inspect_default_lists_inputs_outputs_parameters_first_with_descriptions(injection_fmu):
    """`ilc inspect default`: the shipped model; internals only with --all; the plant: block says default."""
    from click.testing import CliRunner

    from ilc.cli import cli

    r = CliRunner().invoke(cli, ["inspect", "default"])
    assert r.exit_code == 0, r.output
    table = r.stdout.split("A plant: block")[0]
    rows = [line.split() for line in table.splitlines() if line.startswith("  ") and len(line.split()) > 3]
    order = {"input": 0, "output": 1, "parameter": 2, "local": 3}
    causalities = [row[1] for row in rows if row[1] in order]
    assert len(causalities) > 30
    assert causalities == sorted(causalities, key=order.get) and causalities[0] == "input"
    names = [row[0] for row in rows]
    assert not [n for n in names if n.startswith(("der(", "_assign_"))] and "--all lists them" in table
    k_melt = next(line for line in table.splitlines() if line.split()[:1] == ["mould.K_melt"])
    assert "Pa" in k_melt and "Bulk modulus of the melt" in k_melt        # the Modelica description string
    block = yaml.safe_load(r.stdout.split("check them):", 1)[1])["plant"]
    assert block["fmu"] == "default" and "relative to the campaign" not in r.stdout
    every = CliRunner().invoke(cli, ["inspect", "default", "--all"])
    assert "der(ram.x)" in every.stdout and "_assign_x" in every.stdout


def test_campaigns_lists_campaigns_moulds_and_sweeps_and_copies_them(tmp_path):
    from click.testing import CliRunner

    from ilc.cli import cli
    from ilc.paths import CAMPAIGNS

    r = CliRunner().invoke(cli, ["campaigns"])
    assert r.exit_code == 0
    for f in [*CAMPAIGNS.glob("*.yaml"), *CAMPAIGNS.glob("moulds/*.yaml"), *CAMPAIGNS.glob("sweeps/*.yaml")]:
        assert str(f) in r.stdout, f
    assert "sweeps (ilc sweep FILE):" in r.stdout and "moulds (mould: NAME):" in r.stdout
    r = CliRunner().invoke(cli, ["campaigns", "--copy", str(tmp_path / "mine")])
    assert r.exit_code == 0
    copied = {p.relative_to(tmp_path / "mine").as_posix() for p in (tmp_path / "mine").rglob("*.yaml")}
    assert copied == {p.relative_to(CAMPAIGNS).as_posix() for p in CAMPAIGNS.rglob("*.yaml")}
    assert CliRunner().invoke(cli, ["campaigns", "--copy", str(tmp_path / "mine")]).exit_code == 1   # no overwrite


def test_shipped_comments_fit_a_tool_install():
    from ilc.paths import CAMPAIGNS

    for f in CAMPAIGNS.rglob("*.yaml"):
        assert "make fmu" not in f.read_text(), f
