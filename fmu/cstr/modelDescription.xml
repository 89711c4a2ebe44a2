<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="CSTR"
  guid="{6f1d3c2a-9b7e-4c55-8a10-cstr00000001}"
  description="Continuously stirred tank reactor with an exothermic first-order reaction and a cooling jacket (Bo, Yin and Liu, CIS-enhanced safe RL, Sec. 5.1, Table 1). Time in minutes."
  generationTool="plantsim fmu/build.py"
  variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="CSTR"
    canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false"
    maxOutputDerivativeOrder="0"
    canRunAsynchronuously="false"
    canBeInstantiatedOnlyOncePerProcess="false"
    canNotUseMemoryManagementFunctions="false"
    canGetAndSetFMUstate="true"
    canSerializeFMUstate="true"
    providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="cstr.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="mol/L"/>
    <Unit name="K"/>
    <Unit name="L/min"/>
    <Unit name="L"/>
    <Unit name="1/min"/>
    <Unit name="J/mol"/>
    <Unit name="g/L"/>
    <Unit name="J/(g.K)"/>
    <Unit name="J/(min.K)"/>
    <Unit name="1"/>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="errors: rejected values, failed steps"/>
    <Category name="logAll" description="everything else"/>
  </LogCategories>
  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.1"/>
  <ModelVariables>
    <!-- 1 --><ScalarVariable name="cA" valueReference="0" causality="output" variability="continuous" initial="exact" description="concentration of A in the reactor">
      <Real unit="mol/L" min="0.0" max="100.0" start="0.5"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="T" valueReference="1" causality="output" variability="continuous" initial="exact" description="reactor temperature">
      <Real unit="K" min="1.0" max="2000.0" start="350.0"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="Tc" valueReference="2" causality="input" variability="continuous" description="coolant temperature (manipulated input)">
      <Real unit="K" min="285.0" max="315.0" start="300.0"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="cAf" valueReference="3" causality="input" variability="continuous" description="feed concentration of A">
      <Real unit="mol/L" min="0.0" max="100.0" start="1.0"/>
    </ScalarVariable>
    <!-- 5 --><ScalarVariable name="Tf" valueReference="4" causality="input" variability="continuous" description="feed temperature">
      <Real unit="K" min="200.0" max="600.0" start="350.0"/>
    </ScalarVariable>
    <!-- 6 --><ScalarVariable name="q" valueReference="5" causality="parameter" variability="fixed" initial="exact" description="feed and outlet flow rate">
      <Real unit="L/min" min="1e-12" max="1e9" start="100.0"/>
    </ScalarVariable>
    <!-- 7 --><ScalarVariable name="V" valueReference="6" causality="parameter" variability="fixed" initial="exact" description="reactor volume">
      <Real unit="L" min="1e-12" max="1e9" start="100.0"/>
    </ScalarVariable>
    <!-- 8 --><ScalarVariable name="k0" valueReference="7" causality="parameter" variability="fixed" initial="exact" description="Arrhenius pre-exponential factor">
      <Real unit="1/min" min="0.0" max="1e30" start="7.2e10"/>
    </ScalarVariable>
    <!-- 9 --><ScalarVariable name="E_R" valueReference="8" causality="parameter" variability="fixed" initial="exact" description="activation energy over the gas constant, E/R">
      <Real unit="K" min="0.0" max="1e6" start="8750.0"/>
    </ScalarVariable>
    <!-- 10 --><ScalarVariable name="minus_dH" valueReference="9" causality="parameter" variability="fixed" initial="exact" description="heat of reaction with its sign flipped, -dH (positive: exothermic)">
      <Real unit="J/mol" min="-1e9" max="1e9" start="50000.0"/>
    </ScalarVariable>
    <!-- 11 --><ScalarVariable name="rho" valueReference="10" causality="parameter" variability="fixed" initial="exact" description="density of the mixture">
      <Real unit="g/L" min="1e-12" max="1e9" start="1000.0"/>
    </ScalarVariable>
    <!-- 12 --><ScalarVariable name="cp" valueReference="11" causality="parameter" variability="fixed" initial="exact" description="heat capacity of the mixture">
      <Real unit="J/(g.K)" min="1e-12" max="1e9" start="0.239"/>
    </ScalarVariable>
    <!-- 13 --><ScalarVariable name="UA" valueReference="12" causality="parameter" variability="fixed" initial="exact" description="jacket heat transfer coefficient times area">
      <Real unit="J/(min.K)" min="0.0" max="1e12" start="50000.0"/>
    </ScalarVariable>
    <!-- 14 --><ScalarVariable name="rtol" valueReference="13" causality="parameter" variability="fixed" initial="exact" description="relative error tolerance of the Dormand-Prince 5(4) integrator inside doStep">
      <Real unit="1" min="1e-14" max="0.01" start="1e-10"/>
    </ScalarVariable>
    <!-- 15 --><ScalarVariable name="atol" valueReference="14" causality="parameter" variability="fixed" initial="exact" description="absolute error tolerance of the integrator (same units as each state)">
      <Real unit="1" min="1e-14" max="1.0" start="1e-10"/>
    </ScalarVariable>
    <!-- 16 --><ScalarVariable name="max_steps" valueReference="0" causality="parameter" variability="fixed" initial="exact" description="maximum number of integrator steps per doStep">
      <Integer min="1" start="100000"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1"/>
      <Unknown index="2"/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
