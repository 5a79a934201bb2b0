<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="AUV5DOF"
  guid="@INSTANTIATION_TOKEN@"
  description="Reference 5-DOF underactuated AUV (He et al. 2025, Eq. 11)"
  generationTool="auv-cosim fmus/build.py"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="AUV5DOF" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </ModelExchange>

  <CoSimulation modelIdentifier="AUV5DOF" canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false" canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false" providesDirectionalDerivative="false">
@SOURCE_FILES@
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="m">
      <BaseUnit m="1"/>
    </Unit>
    <Unit name="rad">
      <BaseUnit rad="1"/>
      <DisplayUnit name="deg" factor="57.29577951308232"/>
    </Unit>
    <Unit name="m/s">
      <BaseUnit m="1" s="-1"/>
    </Unit>
    <Unit name="rad/s">
      <BaseUnit rad="1" s="-1"/>
      <DisplayUnit name="deg/s" factor="57.29577951308232"/>
    </Unit>
    <Unit name="m/s2">
      <BaseUnit m="1" s="-2"/>
    </Unit>
    <Unit name="rad/s2">
      <BaseUnit rad="1" s="-2"/>
    </Unit>
    <Unit name="N">
      <BaseUnit kg="1" m="1" s="-2"/>
    </Unit>
    <Unit name="N.m">
      <BaseUnit kg="1" m="2" s="-2"/>
    </Unit>
    <Unit name="kg">
      <BaseUnit kg="1"/>
    </Unit>
    <Unit name="kg.m2">
      <BaseUnit kg="1" m="2"/>
    </Unit>
    <Unit name="kg/s">
      <BaseUnit kg="1" s="-1"/>
    </Unit>
    <Unit name="kg/m">
      <BaseUnit kg="1" m="-1"/>
    </Unit>
    <Unit name="kg.m2/s">
      <BaseUnit kg="1" m="2" s="-1"/>
    </Unit>
    <Unit name="s">
      <BaseUnit s="1"/>
    </Unit>
  </UnitDefinitions>

  <TypeDefinitions>
    <SimpleType name="Position">
      <Real quantity="Length" unit="m"/>
    </SimpleType>
    <SimpleType name="Angle">
      <Real quantity="Angle" unit="rad" displayUnit="deg"/>
    </SimpleType>
    <SimpleType name="Velocity">
      <Real quantity="Velocity" unit="m/s"/>
    </SimpleType>
    <SimpleType name="AngularVelocity">
      <Real quantity="AngularVelocity" unit="rad/s" displayUnit="deg/s"/>
    </SimpleType>
    <SimpleType name="Acceleration">
      <Real quantity="Acceleration" unit="m/s2"/>
    </SimpleType>
    <SimpleType name="AngularAcceleration">
      <Real quantity="AngularAcceleration" unit="rad/s2"/>
    </SimpleType>
    <SimpleType name="Force">
      <Real quantity="Force" unit="N"/>
    </SimpleType>
    <SimpleType name="Torque">
      <Real quantity="Torque" unit="N.m"/>
    </SimpleType>
    <SimpleType name="Mass">
      <Real quantity="Mass" unit="kg"/>
    </SimpleType>
    <SimpleType name="Inertia">
      <Real quantity="MomentOfInertia" unit="kg.m2"/>
    </SimpleType>
    <SimpleType name="LinearDamping">
      <Real quantity="LinearDampingCoefficient" unit="kg/s"/>
    </SimpleType>
    <SimpleType name="QuadraticDamping">
      <Real quantity="QuadraticDampingCoefficient" unit="kg/m"/>
    </SimpleType>
    <SimpleType name="RotationalLinearDamping">
      <Real quantity="RotationalLinearDampingCoefficient" unit="kg.m2/s"/>
    </SimpleType>
    <SimpleType name="RotationalQuadraticDamping">
      <Real quantity="RotationalQuadraticDampingCoefficient" unit="kg.m2"/>
    </SimpleType>
  </TypeDefinitions>

  <DefaultExperiment startTime="0.0" stopTime="60.0" stepSize="0.01"/>

  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous" description="simulation time [s]">
      <Real unit="s"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="x" valueReference="1" causality="output" variability="continuous" initial="calculated" description="x-position in the earth-fixed (NED) frame (state; starts at x0)">
      <Real declaredType="Position"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="y" valueReference="2" causality="output" variability="continuous" initial="calculated" description="y-position in the earth-fixed frame (state; starts at y0)">
      <Real declaredType="Position"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="z" valueReference="3" causality="output" variability="continuous" initial="calculated" description="depth, z positive down (state; starts at z0)">
      <Real declaredType="Position"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="theta" valueReference="4" causality="output" variability="continuous" initial="calculated" description="pitch angle (state; starts at theta0)">
      <Real declaredType="Angle"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="psi" valueReference="5" causality="output" variability="continuous" initial="calculated" description="yaw angle (state; starts at psi0)">
      <Real declaredType="Angle"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="u" valueReference="6" causality="output" variability="continuous" initial="calculated" description="surge velocity (state; starts at u0)">
      <Real declaredType="Velocity"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="v" valueReference="7" causality="output" variability="continuous" initial="calculated" description="sway velocity (state; starts at v0)">
      <Real declaredType="Velocity"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="w" valueReference="8" causality="output" variability="continuous" initial="calculated" description="heave velocity (state; starts at w0)">
      <Real declaredType="Velocity"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="q" valueReference="9" causality="output" variability="continuous" initial="calculated" description="pitch rate (state; starts at q0)">
      <Real declaredType="AngularVelocity"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="r" valueReference="10" causality="output" variability="continuous" initial="calculated" description="yaw rate (state; starts at r0)">
      <Real declaredType="AngularVelocity"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="der(x)" valueReference="11" causality="local" variability="continuous" initial="calculated" description="derivative of x">
      <Real declaredType="Velocity" derivative="2"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="der(y)" valueReference="12" causality="local" variability="continuous" initial="calculated" description="derivative of y">
      <Real declaredType="Velocity" derivative="3"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="der(z)" valueReference="13" causality="local" variability="continuous" initial="calculated" description="derivative of z">
      <Real declaredType="Velocity" derivative="4"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="der(theta)" valueReference="14" causality="local" variability="continuous" initial="calculated" description="derivative of theta">
      <Real declaredType="AngularVelocity" derivative="5"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="der(psi)" valueReference="15" causality="local" variability="continuous" initial="calculated" description="derivative of psi">
      <Real declaredType="AngularVelocity" derivative="6"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="der(u)" valueReference="16" causality="local" variability="continuous" initial="calculated" description="derivative of u">
      <Real declaredType="Acceleration" derivative="7"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="der(v)" valueReference="17" causality="local" variability="continuous" initial="calculated" description="derivative of v">
      <Real declaredType="Acceleration" derivative="8"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="der(w)" valueReference="18" causality="local" variability="continuous" initial="calculated" description="derivative of w">
      <Real declaredType="Acceleration" derivative="9"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="der(q)" valueReference="19" causality="local" variability="continuous" initial="calculated" description="derivative of q">
      <Real declaredType="AngularAcceleration" derivative="10"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="der(r)" valueReference="20" causality="local" variability="continuous" initial="calculated" description="derivative of r">
      <Real declaredType="AngularAcceleration" derivative="11"/>
    </ScalarVariable>
    <!-- 22 -->
    <ScalarVariable name="tau_u" valueReference="21" causality="input" variability="continuous" description="surge thrust force">
      <Real declaredType="Force" start="0.0"/>
    </ScalarVariable>
    <!-- 23 -->
    <ScalarVariable name="tau_q" valueReference="22" causality="input" variability="continuous" description="pitch control moment">
      <Real declaredType="Torque" start="0.0"/>
    </ScalarVariable>
    <!-- 24 -->
    <ScalarVariable name="tau_r" valueReference="23" causality="input" variability="continuous" description="yaw control moment">
      <Real declaredType="Torque" start="0.0"/>
    </ScalarVariable>
    <!-- 25 -->
    <ScalarVariable name="tau_d1" valueReference="24" causality="input" variability="continuous" description="surge disturbance force">
      <Real declaredType="Force" start="0.0"/>
    </ScalarVariable>
    <!-- 26 -->
    <ScalarVariable name="tau_d2" valueReference="25" causality="input" variability="continuous" description="sway disturbance force">
      <Real declaredType="Force" start="0.0"/>
    </ScalarVariable>
    <!-- 27 -->
    <ScalarVariable name="tau_d3" valueReference="26" causality="input" variability="continuous" description="heave disturbance force">
      <Real declaredType="Force" start="0.0"/>
    </ScalarVariable>
    <!-- 28 -->
    <ScalarVariable name="tau_d4" valueReference="27" causality="input" variability="continuous" description="pitch disturbance moment">
      <Real declaredType="Torque" start="0.0"/>
    </ScalarVariable>
    <!-- 29 -->
    <ScalarVariable name="tau_d5" valueReference="28" causality="input" variability="continuous" description="yaw disturbance moment">
      <Real declaredType="Torque" start="0.0"/>
    </ScalarVariable>
    <!-- 30 -->
    <ScalarVariable name="M" valueReference="29" causality="parameter" variability="tunable" initial="exact" description="vehicle mass">
      <Real declaredType="Mass" start="33.68"/>
    </ScalarVariable>
    <!-- 31 -->
    <ScalarVariable name="I_yy" valueReference="30" causality="parameter" variability="tunable" initial="exact" description="pitch moment of inertia">
      <Real declaredType="Inertia" start="3.54"/>
    </ScalarVariable>
    <!-- 32 -->
    <ScalarVariable name="I_zz" valueReference="31" causality="parameter" variability="tunable" initial="exact" description="yaw moment of inertia">
      <Real declaredType="Inertia" start="3.54"/>
    </ScalarVariable>
    <!-- 33 -->
    <ScalarVariable name="X_udot" valueReference="32" causality="parameter" variability="tunable" initial="exact" description="surge added mass">
      <Real declaredType="Mass" start="-0.93"/>
    </ScalarVariable>
    <!-- 34 -->
    <ScalarVariable name="Y_vdot" valueReference="33" causality="parameter" variability="tunable" initial="exact" description="sway added mass">
      <Real declaredType="Mass" start="-35.5"/>
    </ScalarVariable>
    <!-- 35 -->
    <ScalarVariable name="Z_wdot" valueReference="34" causality="parameter" variability="tunable" initial="exact" description="heave added mass">
      <Real declaredType="Mass" start="-35.5"/>
    </ScalarVariable>
    <!-- 36 -->
    <ScalarVariable name="M_qdot" valueReference="35" causality="parameter" variability="tunable" initial="exact" description="pitch added inertia">
      <Real declaredType="Inertia" start="-4.88"/>
    </ScalarVariable>
    <!-- 37 -->
    <ScalarVariable name="N_rdot" valueReference="36" causality="parameter" variability="tunable" initial="exact" description="yaw added inertia">
      <Real declaredType="Inertia" start="-4.88"/>
    </ScalarVariable>
    <!-- 38 -->
    <ScalarVariable name="X_u" valueReference="37" causality="parameter" variability="tunable" initial="exact" description="linear surge damping">
      <Real declaredType="LinearDamping" start="-8.105"/>
    </ScalarVariable>
    <!-- 39 -->
    <ScalarVariable name="X_uu" valueReference="38" causality="parameter" variability="tunable" initial="exact" description="quadratic surge damping">
      <Real declaredType="QuadraticDamping" start="-3.9"/>
    </ScalarVariable>
    <!-- 40 -->
    <ScalarVariable name="Y_v" valueReference="39" causality="parameter" variability="tunable" initial="exact" description="linear sway damping">
      <Real declaredType="LinearDamping" start="-62.025"/>
    </ScalarVariable>
    <!-- 41 -->
    <ScalarVariable name="Y_vv" valueReference="40" causality="parameter" variability="tunable" initial="exact" description="quadratic sway damping">
      <Real declaredType="QuadraticDamping" start="-131.0"/>
    </ScalarVariable>
    <!-- 42 -->
    <ScalarVariable name="Z_w" valueReference="41" causality="parameter" variability="tunable" initial="exact" description="linear heave damping">
      <Real declaredType="LinearDamping" start="-61.701"/>
    </ScalarVariable>
    <!-- 43 -->
    <ScalarVariable name="Z_ww" valueReference="42" causality="parameter" variability="tunable" initial="exact" description="quadratic heave damping">
      <Real declaredType="QuadraticDamping" start="-131.0"/>
    </ScalarVariable>
    <!-- 44 -->
    <ScalarVariable name="M_q" valueReference="43" causality="parameter" variability="tunable" initial="exact" description="linear pitch damping">
      <Real declaredType="RotationalLinearDamping" start="-42.637"/>
    </ScalarVariable>
    <!-- 45 -->
    <ScalarVariable name="M_qq" valueReference="44" causality="parameter" variability="tunable" initial="exact" description="quadratic pitch damping">
      <Real declaredType="RotationalQuadraticDamping" start="-188.0"/>
    </ScalarVariable>
    <!-- 46 -->
    <ScalarVariable name="N_r" valueReference="45" causality="parameter" variability="tunable" initial="exact" description="linear yaw damping">
      <Real declaredType="RotationalLinearDamping" start="-48.776"/>
    </ScalarVariable>
    <!-- 47 -->
    <ScalarVariable name="N_rr" valueReference="46" causality="parameter" variability="tunable" initial="exact" description="quadratic yaw damping">
      <Real declaredType="RotationalQuadraticDamping" start="-94.0"/>
    </ScalarVariable>
    <!-- 48 -->
    <ScalarVariable name="W" valueReference="47" causality="parameter" variability="tunable" initial="exact" description="weight (= buoyancy), for the restoring moment g4 = BG_z W sin(theta)">
      <Real declaredType="Force" start="330.4"/>
    </ScalarVariable>
    <!-- 49 -->
    <ScalarVariable name="BG_z" valueReference="48" causality="parameter" variability="tunable" initial="exact" description="metacentric height: centre of gravity below the centre of buoyancy (0: g4 = 0)">
      <Real declaredType="Position" start="0.0"/>
    </ScalarVariable>
    <!-- 50 -->
    <ScalarVariable name="x0" valueReference="49" causality="parameter" variability="fixed" initial="exact" description="initial x-position in the earth-fixed (NED) frame">
      <Real declaredType="Position" start="0.0"/>
    </ScalarVariable>
    <!-- 51 -->
    <ScalarVariable name="y0" valueReference="50" causality="parameter" variability="fixed" initial="exact" description="initial y-position in the earth-fixed frame">
      <Real declaredType="Position" start="0.0"/>
    </ScalarVariable>
    <!-- 52 -->
    <ScalarVariable name="z0" valueReference="51" causality="parameter" variability="fixed" initial="exact" description="initial depth, z positive down">
      <Real declaredType="Position" start="0.0"/>
    </ScalarVariable>
    <!-- 53 -->
    <ScalarVariable name="theta0" valueReference="52" causality="parameter" variability="fixed" initial="exact" description="initial pitch angle">
      <Real declaredType="Angle" start="0.0"/>
    </ScalarVariable>
    <!-- 54 -->
    <ScalarVariable name="psi0" valueReference="53" causality="parameter" variability="fixed" initial="exact" description="initial yaw angle">
      <Real declaredType="Angle" start="0.0"/>
    </ScalarVariable>
    <!-- 55 -->
    <ScalarVariable name="u0" valueReference="54" causality="parameter" variability="fixed" initial="exact" description="initial surge velocity">
      <Real declaredType="Velocity" start="0.0"/>
    </ScalarVariable>
    <!-- 56 -->
    <ScalarVariable name="v0" valueReference="55" causality="parameter" variability="fixed" initial="exact" description="initial sway velocity">
      <Real declaredType="Velocity" start="0.0"/>
    </ScalarVariable>
    <!-- 57 -->
    <ScalarVariable name="w0" valueReference="56" causality="parameter" variability="fixed" initial="exact" description="initial heave velocity">
      <Real declaredType="Velocity" start="0.0"/>
    </ScalarVariable>
    <!-- 58 -->
    <ScalarVariable name="q0" valueReference="57" causality="parameter" variability="fixed" initial="exact" description="initial pitch rate">
      <Real declaredType="AngularVelocity" start="0.0"/>
    </ScalarVariable>
    <!-- 59 -->
    <ScalarVariable name="r0" valueReference="58" causality="parameter" variability="fixed" initial="exact" description="initial yaw rate">
      <Real declaredType="AngularVelocity" start="0.0"/>
    </ScalarVariable>
    <!-- 60 -->
    <ScalarVariable name="n_substeps" valueReference="59" causality="parameter" variability="fixed" initial="exact" description="Co-Simulation: classical RK4 substeps per communication step">
      <Integer start="10" min="1"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="2" dependencies="2"/>
      <Unknown index="3" dependencies="3"/>
      <Unknown index="4" dependencies="4"/>
      <Unknown index="5" dependencies="5"/>
      <Unknown index="6" dependencies="6"/>
      <Unknown index="7" dependencies="7"/>
      <Unknown index="8" dependencies="8"/>
      <Unknown index="9" dependencies="9"/>
      <Unknown index="10" dependencies="10"/>
      <Unknown index="11" dependencies="11"/>
    </Outputs>
    <Derivatives>
      <Unknown index="12" dependencies="7 8 9 5 6"/>
      <Unknown index="13" dependencies="7 8 9 5 6"/>
      <Unknown index="14" dependencies="7 9 5"/>
      <Unknown index="15" dependencies="10"/>
      <Unknown index="16" dependencies="5 11"/>
      <Unknown index="17" dependencies="7 8 9 10 11 22 25"/>
      <Unknown index="18" dependencies="7 8 11 26"/>
      <Unknown index="19" dependencies="7 9 10 27"/>
      <Unknown index="20" dependencies="5 7 9 10 23 28"/>
      <Unknown index="21" dependencies="7 8 11 24 29"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2" dependencies="50"/>
      <Unknown index="3" dependencies="51"/>
      <Unknown index="4" dependencies="52"/>
      <Unknown index="5" dependencies="53"/>
      <Unknown index="6" dependencies="54"/>
      <Unknown index="7" dependencies="55"/>
      <Unknown index="8" dependencies="56"/>
      <Unknown index="9" dependencies="57"/>
      <Unknown index="10" dependencies="58"/>
      <Unknown index="11" dependencies="59"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="20"/>
      <Unknown index="21"/>
    </InitialUnknowns>
  </ModelStructure>

</fmiModelDescription>
