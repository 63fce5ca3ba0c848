"""Plant systems from SSP files: the shipped market SSD gives the very
trajectories of fixed_demand.toml; mistakes in an SSP are named; an .ssp
archive that carries FMUs from elsewhere runs as it is."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from lxml import etree

import fmpy
from nesc_cosim import master, scenario, ssp
from conftest import SCENARIOS, build_own_plant

SSD_DIR = SCENARIOS / "ssp" / "fixed_demand"
SCHEMA = os.path.join(os.path.dirname(fmpy.__file__), "ssp", "schema")


@pytest.mark.parametrize("name,xsd", [("SystemStructure.ssd", "SystemStructureDescription.xsd"),
                                      ("paper.ssv", "SystemStructureParameterValues.xsd"),
                                      ("high_demand.ssv", "SystemStructureParameterValues.xsd")])
def test_shipped_files_follow_the_ssp_schema(name, xsd):
    schema = etree.XMLSchema(file=os.path.join(SCHEMA, xsd))
    assert schema.validate(etree.parse(str(SSD_DIR / name))), schema.error_log


def test_ssp_scenario_gives_the_same_trajectories():
    a = scenario.load(SCENARIOS / "fixed_demand.toml")
    b = scenario.load(SCENARIOS / "fixed_demand_ssp.toml")
    (ra, ta), (rb, tb) = master.simulate(a), master.simulate(b)
    assert ra.status == rb.status == "ok"
    np.testing.assert_allclose(tb.data[: tb.rows], ta.data[: ta.rows], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rb.final["u"], ra.final["u"], rtol=1e-12, atol=1e-12)


def test_parameter_set_and_single_overrides(tmp_path):
    sc = scenario.load(SCENARIOS / "fixed_demand_ssp.toml", [("system.parameter_set", "high_demand.ssv")])
    params = {f.name: dict((p[0], p[3]) for p in f.parameters) for f in sc.fmus}
    assert params["market"]["U_d"] == 400.0 and params["producer1"]["U"] == 172.0   # ssv on top of the SSD's
    sc = scenario.load(SCENARIOS / "fixed_demand_ssp.toml", [("system.parameters.producer2.U", 50.0)])
    params = {f.name: dict((p[0], p[3]) for p in f.parameters) for f in sc.fmus}
    assert params["producer2"]["U"] == 50.0 and params["market"]["U_d"] == 350.0


def broken(tmp_path, old: str, new: str, file: str = "SystemStructure.ssd"):
    folder = tmp_path / "ssp" / "fixed_demand"
    shutil.copytree(SSD_DIR, folder)
    text = (folder / file).read_text()
    assert old in text
    (folder / file).write_text(text.replace(old, new, 1))
    scn = tmp_path / "s.toml"
    scn.write_text((SCENARIOS / "fixed_demand_ssp.toml").read_text())
    return scn


def check_fails(cli, path, *words):
    r = cli("check", str(path))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    return r.stderr


def test_missing_fmu(cli, tmp_path):
    scn = broken(tmp_path, 'source="resources/Market.fmu"', 'source="resources/Gone.fmu"')
    text = scn.read_text().replace(', "resources/Market.fmu" = { fmu = "Market", build = { N = 3 } }', "")
    scn.write_text(text)
    check_fails(cli, scn, f"{scn}: system.ssp:", "the FMU 'resources/Gone.fmu' of component 'market' is missing")


def test_connector_not_in_its_fmu(cli, tmp_path):
    scn = broken(tmp_path, '<ssd:Connector name="J" kind="output"><ssc:Real/></ssd:Connector>',
                 '<ssd:Connector name="J" kind="output"><ssc:Real/></ssd:Connector>'
                 '<ssd:Connector name="cost" kind="output"><ssc:Real/></ssd:Connector>')
    check_fails(cli, scn, "system.ssp", "connector 'producer1.cost' is not a variable of its FMU")


def test_connector_of_the_wrong_kind(cli, tmp_path):
    scn = broken(tmp_path, '<ssd:Connector name="grad" kind="output">', '<ssd:Connector name="grad" kind="input">')
    check_fails(cli, scn, "connector 'market.grad' is declared input, but the FMU's variable is an output")


def test_unconnected_input_that_no_agent_drives(cli, tmp_path):
    scn = broken(tmp_path, '<ssd:Connection startConnector="lambda" endElement="market" endConnector="lambda"/>', "")
    check_fails(cli, scn, "input connector 'market.lambda' is connected to nothing and no agent drives it")


def test_schema_violation(cli, tmp_path):
    scn = broken(tmp_path, '<ssd:Connector name="U_d" kind="parameter">', '<ssd:Connector name="U_d" kind="knob">')
    check_fails(cli, scn, "violates the SSP schema (SystemStructureDescription.xsd)", "knob")


def test_parameter_set_schema_violation(cli, tmp_path):
    scn = broken(tmp_path, '<ssv:Real value="350.0"/>', '<ssv:Real value="lots"/>', file="paper.ssv")
    check_fails(cli, scn, "paper.ssv violates the SSP schema")


def test_parameter_for_a_variable_the_fmu_lacks(cli, tmp_path):
    scn = broken(tmp_path, 'name="market.U_d"', 'name="market.demand"', file="paper.ssv")
    check_fails(cli, scn, "component 'market'", "has no variable 'demand'")


def test_connection_to_an_undeclared_connector(cli, tmp_path):
    scn = broken(tmp_path, 'startElement="producer1" startConnector="J"', 'startElement="producer1" startConnector="Q"')
    check_fails(cli, scn, "fixed_demand: connection names connector 'Q', which producer1 does not declare")


def test_agent_names_an_unknown_system_connector(cli, tmp_path):
    r = cli("check", str(SCENARIOS / "fixed_demand_ssp.toml"), "--set", "agents.producer1.drives=market_system.u9")
    assert r.returncode == 2 and "system 'market_system' has no input connector 'u9'" in r.stderr


COURNOT_SSD = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="Duopoly">
  <ssd:System name="duopoly">
    <ssd:Elements>
      <ssd:Component name="firms" source="resources/Cournot.fmu" type="application/x-fmu-sharedlibrary">
        <ssd:Connectors>
          <ssd:Connector name="q_a" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="q_b" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="profit_a" kind="output"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="profit_b" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding>
            <ssd:ParameterValues>
              <ssv:ParameterSet version="1.0" name="market">
                <ssv:Parameters>
                  <ssv:Parameter name="alpha"><ssv:Real value="12.0"/></ssv:Parameter>
                  <ssv:Parameter name="c"><ssv:Real value="3.0"/></ssv:Parameter>
                </ssv:Parameters>
              </ssv:ParameterSet>
            </ssd:ParameterValues>
          </ssd:ParameterBinding>
        </ssd:ParameterBindings>
      </ssd:Component>
    </ssd:Elements>
  </ssd:System>
</ssd:SystemStructureDescription>
"""


def test_ssp_archive_with_fmus_from_elsewhere(tmp_path):
    import test_foreign_fmu as foreign

    built = build_own_plant(tmp_path, "Cournot", foreign.COURNOT_TOML, foreign.COURNOT_C)
    src = tmp_path / "ssd"
    src.mkdir()
    (src / "SystemStructure.ssd").write_text(COURNOT_SSD)
    ssp.pack(src, tmp_path / "duopoly.ssp", {"resources/Cournot.fmu": built})
    text = foreign.SCENARIO.replace('[fmus.duopoly]\nfmu = "plants/Cournot.fmu"\n'
                                    'parameters = { alpha = 12.0, beta = 1.0, c = 3.0 }\n',
                                    '[system]\nssp = "duopoly.ssp"\n')
    text = text.replace('"duopoly.q_a"', '"firms.q_a"').replace('"duopoly.q_b"', '"firms.q_b"')
    text = text.replace('"duopoly.profit_a"', '"firms.profit_a"').replace('"duopoly.profit_b"', '"firms.profit_b"')
    (tmp_path / "s.toml").write_text(text)
    sc = scenario.load(tmp_path / "s.toml")
    assert sc.fmus[0].path.parent.name == "resources" and "fmus" not in sc.fmus[0].path.parts[-3:]
    result, trace = master.simulate(sc)
    assert result.status == "ok", result.message
    np.testing.assert_allclose(result.final["u"][0], [3.0, 3.0], atol=0.03)   # (alpha - c) / 3 beta
