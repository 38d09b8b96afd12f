<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="StateSpace3" instantiationToken="{3b1e6a52-7c0e-4d3a-9a53-cladp0000003}"
  description="x' = A x + B u, y = x, with n and m structural (a test FMU of cladp-verify)"
  generationTool="hand-written (cladp-verify tests)" variableNamingConvention="structured">
  <ModelExchange modelIdentifier="StateSpace3" canGetAndSetFMUState="false"/>
  <CoSimulation modelIdentifier="StateSpace3" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="false"/>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.01"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <UInt64 name="n" valueReference="1" causality="structuralParameter" variability="fixed" start="3" description="number of states"/>
    <UInt64 name="m" valueReference="2" causality="structuralParameter" variability="fixed" start="1" description="number of inputs"/>
    <Float64 name="A" valueReference="3" causality="parameter" variability="fixed" start="0 1 0 0 0 1 -1 -3 -3" description="system matrix, n x n, row-major">
      <Dimension valueReference="1"/><Dimension valueReference="1"/>
    </Float64>
    <Float64 name="B" valueReference="4" causality="parameter" variability="fixed" start="0 0 1" description="input matrix, n x m">
      <Dimension valueReference="1"/><Dimension valueReference="2"/>
    </Float64>
    <Float64 name="x0" valueReference="5" causality="parameter" variability="fixed" start="1 0 0" description="initial state">
      <Dimension valueReference="1"/>
    </Float64>
    <Float64 name="u" valueReference="6" causality="input" start="0" description="input">
      <Dimension valueReference="2"/>
    </Float64>
    <Float64 name="x" valueReference="7" causality="local" variability="continuous" initial="calculated" description="state, x(0) = x0">
      <Dimension valueReference="1"/>
    </Float64>
    <Float64 name="der(x)" valueReference="8" causality="local" variability="continuous" derivative="7" initial="calculated">
      <Dimension valueReference="1"/>
    </Float64>
    <Float64 name="y" valueReference="9" causality="output" variability="continuous" initial="calculated" description="output, y = x">
      <Dimension valueReference="1"/>
    </Float64>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="9"/>
    <ContinuousStateDerivative valueReference="8"/>
    <InitialUnknown valueReference="7"/>
    <InitialUnknown valueReference="8"/>
    <InitialUnknown valueReference="9"/>
  </ModelStructure>
</fmiModelDescription>
