<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="TierGenerator"
  description="Generator with a first-order lag and a two-tier fuel tariff switched at the state event P = Pt"
  generationTool="nesc-cosim tests (Reference-FMUs framework)"
  guid="{6B1F3E2A-7C44-4D1B-9E0A-2F5C8D9B7A31}"
  numberOfEventIndicators="1">

  <ModelExchange modelIdentifier="TierGenerator" canNotUseMemoryManagementFunctions="true"/>

  <CoSimulation modelIdentifier="TierGenerator" canHandleVariableCommunicationStepSize="true" canNotUseMemoryManagementFunctions="true"/>

  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="kW"><BaseUnit kg="1" m="2" s="-3" factor="1000"/></Unit>
    <Unit name="kW/s"><BaseUnit kg="1" m="2" s="-4" factor="1000"/></Unit>
  </UnitDefinitions>

  <DefaultExperiment startTime="0" stopTime="10" stepSize="1e-2"/>

  <ModelVariables>
    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous" description="Simulation time">
      <Real unit="s"/>
    </ScalarVariable>
    <ScalarVariable name="tau" valueReference="1" causality="parameter" variability="fixed" initial="exact" description="time constant of the lag">
      <Real unit="s" start="1.0"/>
    </ScalarVariable>
    <ScalarVariable name="Pref" valueReference="2" causality="parameter" variability="fixed" initial="exact" description="output that minimises the lower tier's cost">
      <Real unit="kW" start="3.0"/>
    </ScalarVariable>
    <ScalarVariable name="Pt" valueReference="3" causality="parameter" variability="fixed" initial="exact" description="output above which the upper tier's tariff applies">
      <Real unit="kW" start="4.0"/>
    </ScalarVariable>
    <ScalarVariable name="beta" valueReference="4" causality="parameter" variability="fixed" initial="exact" description="upper tier's extra curvature">
      <Real start="1.0"/>
    </ScalarVariable>
    <ScalarVariable name="P0" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="initial output">
      <Real unit="kW" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="u" valueReference="6" causality="input" variability="continuous" description="set-point">
      <Real unit="kW" start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="lambda" valueReference="7" causality="input" variability="continuous" description="commodity price">
      <Real start="0.0"/>
    </ScalarVariable>
    <ScalarVariable name="P" valueReference="8" causality="output" variability="continuous" initial="calculated" description="output power (a continuous state)">
      <Real unit="kW"/>
    </ScalarVariable>
    <ScalarVariable name="der(P)" valueReference="9" causality="local" variability="continuous" initial="calculated" description="derivative of P">
      <Real unit="kW/s" derivative="9"/>
    </ScalarVariable>
    <ScalarVariable name="J" valueReference="10" causality="output" variability="continuous" description="cost (P - Pref)^2 + tier beta (P - Pt)^2 - lambda P">
      <Real/>
    </ScalarVariable>
    <ScalarVariable name="dJ" valueReference="11" causality="output" variability="continuous" description="dJ/dP, of the tier in force">
      <Real/>
    </ScalarVariable>
    <ScalarVariable name="tier" valueReference="12" causality="output" variability="discrete" initial="calculated" description="1 above Pt (set at the state event P = Pt), 0 below">
      <Integer/>
    </ScalarVariable>
    <ScalarVariable name="z" valueReference="13" causality="local" variability="continuous" initial="calculated" description="event indicator P - Pt">
      <Real unit="kW"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="9" dependencies=""/>
      <Unknown index="11" dependencies="9 8"/>
      <Unknown index="12" dependencies="9 8"/>
      <Unknown index="13" dependencies=""/>
    </Outputs>
    <Derivatives>
      <Unknown index="10" dependencies="7 9"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="9" dependencies="6"/>
      <Unknown index="10" dependencies="7 6 2"/>
      <Unknown index="11" dependencies="6 3 4 5 8"/>
      <Unknown index="12" dependencies="6 3 4 5 8"/>
      <Unknown index="13" dependencies="6 4"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
