<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="SENSORS"
  guid="@INSTANTIATION_TOKEN@"
  description="Sensors of the reference AUV system: bias and quantisation per channel"
  generationTool="auv-cosim fmus/build.py"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="SENSORS" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </ModelExchange>

  <CoSimulation modelIdentifier="SENSORS" canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </CoSimulation>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous"><Real unit="s"/></ScalarVariable>
    <!-- 2 --><ScalarVariable name="x" valueReference="1" causality="input" variability="continuous" description="true x"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 3 --><ScalarVariable name="y" valueReference="2" causality="input" variability="continuous" description="true y"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 4 --><ScalarVariable name="z" valueReference="3" causality="input" variability="continuous" description="true z"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 5 --><ScalarVariable name="theta" valueReference="4" causality="input" variability="continuous" description="true theta"><Real unit="rad" start="0"/></ScalarVariable>
    <!-- 6 --><ScalarVariable name="psi" valueReference="5" causality="input" variability="continuous" description="true psi"><Real unit="rad" start="0"/></ScalarVariable>
    <!-- 7 --><ScalarVariable name="u" valueReference="6" causality="input" variability="continuous" description="true u"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 8 --><ScalarVariable name="v" valueReference="7" causality="input" variability="continuous" description="true v"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 9 --><ScalarVariable name="w" valueReference="8" causality="input" variability="continuous" description="true w"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 10 --><ScalarVariable name="q" valueReference="9" causality="input" variability="continuous" description="true q"><Real unit="rad/s" start="0"/></ScalarVariable>
    <!-- 11 --><ScalarVariable name="r" valueReference="10" causality="input" variability="continuous" description="true r"><Real unit="rad/s" start="0"/></ScalarVariable>
    <!-- 12 --><ScalarVariable name="x_m" valueReference="11" causality="output" variability="continuous" description="measured x"><Real unit="m"/></ScalarVariable>
    <!-- 13 --><ScalarVariable name="y_m" valueReference="12" causality="output" variability="continuous" description="measured y"><Real unit="m"/></ScalarVariable>
    <!-- 14 --><ScalarVariable name="z_m" valueReference="13" causality="output" variability="continuous" description="measured z"><Real unit="m"/></ScalarVariable>
    <!-- 15 --><ScalarVariable name="theta_m" valueReference="14" causality="output" variability="continuous" description="measured theta"><Real unit="rad"/></ScalarVariable>
    <!-- 16 --><ScalarVariable name="psi_m" valueReference="15" causality="output" variability="continuous" description="measured psi"><Real unit="rad"/></ScalarVariable>
    <!-- 17 --><ScalarVariable name="u_m" valueReference="16" causality="output" variability="continuous" description="measured u"><Real unit="m/s"/></ScalarVariable>
    <!-- 18 --><ScalarVariable name="v_m" valueReference="17" causality="output" variability="continuous" description="measured v"><Real unit="m/s"/></ScalarVariable>
    <!-- 19 --><ScalarVariable name="w_m" valueReference="18" causality="output" variability="continuous" description="measured w"><Real unit="m/s"/></ScalarVariable>
    <!-- 20 --><ScalarVariable name="q_m" valueReference="19" causality="output" variability="continuous" description="measured q"><Real unit="rad/s"/></ScalarVariable>
    <!-- 21 --><ScalarVariable name="r_m" valueReference="20" causality="output" variability="continuous" description="measured r"><Real unit="rad/s"/></ScalarVariable>
    <!-- 22 --><ScalarVariable name="bias_x" valueReference="21" causality="parameter" variability="fixed" initial="exact" description="bias of x"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 23 --><ScalarVariable name="bias_y" valueReference="22" causality="parameter" variability="fixed" initial="exact" description="bias of y"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 24 --><ScalarVariable name="bias_z" valueReference="23" causality="parameter" variability="fixed" initial="exact" description="bias of z"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 25 --><ScalarVariable name="bias_theta" valueReference="24" causality="parameter" variability="fixed" initial="exact" description="bias of theta"><Real unit="rad" start="0"/></ScalarVariable>
    <!-- 26 --><ScalarVariable name="bias_psi" valueReference="25" causality="parameter" variability="fixed" initial="exact" description="bias of psi"><Real unit="rad" start="0"/></ScalarVariable>
    <!-- 27 --><ScalarVariable name="bias_u" valueReference="26" causality="parameter" variability="fixed" initial="exact" description="bias of u"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 28 --><ScalarVariable name="bias_v" valueReference="27" causality="parameter" variability="fixed" initial="exact" description="bias of v"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 29 --><ScalarVariable name="bias_w" valueReference="28" causality="parameter" variability="fixed" initial="exact" description="bias of w"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 30 --><ScalarVariable name="bias_q" valueReference="29" causality="parameter" variability="fixed" initial="exact" description="bias of q"><Real unit="rad/s" start="0"/></ScalarVariable>
    <!-- 31 --><ScalarVariable name="bias_r" valueReference="30" causality="parameter" variability="fixed" initial="exact" description="bias of r"><Real unit="rad/s" start="0"/></ScalarVariable>
    <!-- 32 --><ScalarVariable name="q_pos" valueReference="31" causality="parameter" variability="fixed" initial="exact" description="quantum (0: none)"><Real unit="m" start="0"/></ScalarVariable>
    <!-- 33 --><ScalarVariable name="q_ang" valueReference="32" causality="parameter" variability="fixed" initial="exact" description="quantum (0: none)"><Real unit="rad" start="0"/></ScalarVariable>
    <!-- 34 --><ScalarVariable name="q_vel" valueReference="33" causality="parameter" variability="fixed" initial="exact" description="quantum (0: none)"><Real unit="m/s" start="0"/></ScalarVariable>
    <!-- 35 --><ScalarVariable name="q_rate" valueReference="34" causality="parameter" variability="fixed" initial="exact" description="quantum (0: none)"><Real unit="rad/s" start="0"/></ScalarVariable>
    <!-- 36 --><ScalarVariable name="unused" valueReference="36" causality="local" variability="continuous" initial="calculated" description="placeholder state (no dynamics)"><Real/></ScalarVariable>
    <!-- 37 --><ScalarVariable name="der(unused)" valueReference="37" causality="local" variability="continuous" initial="calculated"><Real derivative="36"/></ScalarVariable>
    <!-- 38 --><ScalarVariable name="n_substeps" valueReference="35" causality="parameter" variability="fixed" initial="exact"><Integer start="1"/></ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="12" dependencies="2"/>
      <Unknown index="13" dependencies="3"/>
      <Unknown index="14" dependencies="4"/>
      <Unknown index="15" dependencies="5"/>
      <Unknown index="16" dependencies="6"/>
      <Unknown index="17" dependencies="7"/>
      <Unknown index="18" dependencies="8"/>
      <Unknown index="19" dependencies="9"/>
      <Unknown index="20" dependencies="10"/>
      <Unknown index="21" dependencies="11"/>
    </Outputs>
    <Derivatives>
      <Unknown index="37" dependencies=""/>
    </Derivatives>
  </ModelStructure>

</fmiModelDescription>
