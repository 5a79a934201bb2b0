<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="THRUSTERS"
  guid="@INSTANTIATION_TOKEN@"
  description="Thrusters of the reference AUV system: saturation and a first-order lag per channel"
  generationTool="auv-cosim fmus/build.py"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="THRUSTERS" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </ModelExchange>

  <CoSimulation modelIdentifier="THRUSTERS" canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </CoSimulation>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous"><Real unit="s"/></ScalarVariable>
    <!-- 2 --><ScalarVariable name="tau_u_cmd" valueReference="1" causality="input" variability="continuous" description="commanded tau_u"><Real unit="N" start="0"/></ScalarVariable>
    <!-- 3 --><ScalarVariable name="tau_q_cmd" valueReference="2" causality="input" variability="continuous" description="commanded tau_q"><Real unit="N.m" start="0"/></ScalarVariable>
    <!-- 4 --><ScalarVariable name="tau_r_cmd" valueReference="3" causality="input" variability="continuous" description="commanded tau_r"><Real unit="N.m" start="0"/></ScalarVariable>
    <!-- 5 --><ScalarVariable name="tau_u" valueReference="4" causality="output" variability="continuous" description="applied tau_u"><Real unit="N"/></ScalarVariable>
    <!-- 6 --><ScalarVariable name="tau_q" valueReference="5" causality="output" variability="continuous" description="applied tau_q"><Real unit="N.m"/></ScalarVariable>
    <!-- 7 --><ScalarVariable name="tau_r" valueReference="6" causality="output" variability="continuous" description="applied tau_r"><Real unit="N.m"/></ScalarVariable>
    <!-- 8 --><ScalarVariable name="f_u" valueReference="7" causality="local" variability="continuous" initial="calculated" description="lag state"><Real unit="N"/></ScalarVariable>
    <!-- 9 --><ScalarVariable name="f_q" valueReference="8" causality="local" variability="continuous" initial="calculated" description="lag state"><Real unit="N.m"/></ScalarVariable>
    <!-- 10 --><ScalarVariable name="f_r" valueReference="9" causality="local" variability="continuous" initial="calculated" description="lag state"><Real unit="N.m"/></ScalarVariable>
    <!-- 11 --><ScalarVariable name="der(f_u)" valueReference="10" causality="local" variability="continuous" initial="calculated"><Real derivative="8"/></ScalarVariable>
    <!-- 12 --><ScalarVariable name="der(f_q)" valueReference="11" causality="local" variability="continuous" initial="calculated"><Real derivative="9"/></ScalarVariable>
    <!-- 13 --><ScalarVariable name="der(f_r)" valueReference="12" causality="local" variability="continuous" initial="calculated"><Real derivative="10"/></ScalarVariable>
    <!-- 14 --><ScalarVariable name="T" valueReference="13" causality="parameter" variability="fixed" initial="exact" description="time constant (0: ideal)"><Real unit="s" start="0"/></ScalarVariable>
    <!-- 15 --><ScalarVariable name="tau_u_max" valueReference="14" causality="parameter" variability="fixed" initial="exact" description="saturation"><Real unit="N" start="1000000"/></ScalarVariable>
    <!-- 16 --><ScalarVariable name="tau_q_max" valueReference="15" causality="parameter" variability="fixed" initial="exact" description="saturation"><Real unit="N.m" start="1000000"/></ScalarVariable>
    <!-- 17 --><ScalarVariable name="tau_r_max" valueReference="16" causality="parameter" variability="fixed" initial="exact" description="saturation"><Real unit="N.m" start="1000000"/></ScalarVariable>
    <!-- 18 --><ScalarVariable name="n_substeps" valueReference="17" causality="parameter" variability="fixed" initial="exact" description="RK4 substeps per communication step"><Integer start="10"/></ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="5" dependencies="2 8"/>
      <Unknown index="6" dependencies="3 9"/>
      <Unknown index="7" dependencies="4 10"/>
    </Outputs>
    <Derivatives>
      <Unknown index="11" dependencies="2 8"/>
      <Unknown index="12" dependencies="3 9"/>
      <Unknown index="13" dependencies="4 10"/>
    </Derivatives>
  </ModelStructure>

</fmiModelDescription>
