<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="3.0"
  modelName="TierGenerator"
  description="Generator with a first-order lag and a two-tier fuel tariff switched at the state event P = Pt"
  generationTool="nesc-cosim tests (Reference-FMUs framework)"
  instantiationToken="{6B1F3E2A-7C44-4D1B-9E0A-2F5C8D9B7A31}">

  <ModelExchange modelIdentifier="TierGenerator"/>

  <CoSimulation modelIdentifier="TierGenerator" canHandleVariableCommunicationStepSize="true" fixedInternalStepSize="1e-3" hasEventMode="true"/>

  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="kW"><BaseUnit kg="1" m="2" s="-3" factor="1000"/></Unit>
    <Unit name="kW/s"><BaseUnit kg="1" m="2" s="-4" factor="1000"/></Unit>
  </UnitDefinitions>

  <DefaultExperiment startTime="0" stopTime="10" stepSize="1e-2"/>

  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" unit="s" description="Simulation time"/>
    <Float64 name="tau" valueReference="1" causality="parameter" variability="fixed" initial="exact" unit="s" start="1.0" description="time constant of the lag"/>
    <Float64 name="Pref" valueReference="2" causality="parameter" variability="fixed" initial="exact" unit="kW" start="3.0" description="output that minimises the lower tier's cost"/>
    <Float64 name="Pt" valueReference="3" causality="parameter" variability="fixed" initial="exact" unit="kW" start="4.0" description="output above which the upper tier's tariff applies"/>
    <Float64 name="beta" valueReference="4" causality="parameter" variability="fixed" initial="exact" start="1.0" description="upper tier's extra curvature"/>
    <Float64 name="P0" valueReference="5" causality="parameter" variability="fixed" initial="exact" unit="kW" start="0.0" description="initial output"/>
    <Float64 name="u" valueReference="6" causality="input" variability="continuous" unit="kW" start="0.0" description="set-point"/>
    <Float64 name="lambda" valueReference="7" causality="input" variability="continuous" start="0.0" description="commodity price"/>
    <Float64 name="P" valueReference="8" causality="output" variability="continuous" initial="calculated" unit="kW" description="output power (a continuous state)"/>
    <Float64 name="der(P)" valueReference="9" causality="local" variability="continuous" initial="calculated" unit="kW/s" derivative="8" description="derivative of P"/>
    <Float64 name="J" valueReference="10" causality="output" variability="continuous" description="cost (P - Pref)^2 + tier beta (P - Pt)^2 - lambda P"/>
    <Float64 name="dJ" valueReference="11" causality="output" variability="continuous" description="dJ/dP, of the tier in force"/>
    <Int32 name="tier" valueReference="12" causality="output" variability="discrete" initial="calculated" description="1 above Pt (set at the state event P = Pt), 0 below"/>
    <Float64 name="z" valueReference="13" causality="local" variability="continuous" initial="calculated" unit="kW" description="event indicator P - Pt"/>
  </ModelVariables>

  <ModelStructure>
    <Output valueReference="8" dependencies=""/>
    <Output valueReference="10" dependencies="8 7"/>
    <Output valueReference="11" dependencies="8 7"/>
    <Output valueReference="12" dependencies=""/>
    <ContinuousStateDerivative valueReference="9" dependencies="6 8"/>
    <InitialUnknown valueReference="8" dependencies="5"/>
    <InitialUnknown valueReference="9" dependencies="6 5 1"/>
    <InitialUnknown valueReference="10" dependencies="5 2 3 4 7"/>
    <InitialUnknown valueReference="11" dependencies="5 2 3 4 7"/>
    <InitialUnknown valueReference="12" dependencies="5 3"/>
    <EventIndicator valueReference="13"/>
  </ModelStructure>

</fmiModelDescription>
