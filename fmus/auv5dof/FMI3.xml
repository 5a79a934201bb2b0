<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="3.0"
  modelName="AUV5DOF"
  instantiationToken="@INSTANTIATION_TOKEN@"
  description="Reference 5-DOF underactuated AUV (He et al. 2025, Eq. 11)"
  generationTool="auv-cosim fmus/build.py"
  variableNamingConvention="structured">

  <ModelExchange modelIdentifier="AUV5DOF" canGetAndSetFMUState="false" canSerializeFMUState="false" providesDirectionalDerivatives="false" providesAdjointDerivatives="false"/>

  <CoSimulation modelIdentifier="AUV5DOF" canHandleVariableCommunicationStepSize="true" canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false" maxOutputDerivativeOrder="0" canGetAndSetFMUState="false" canSerializeFMUState="false" providesDirectionalDerivatives="false" providesAdjointDerivatives="false"/>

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
    <Float64Type name="Position" quantity="Length" unit="m"/>
    <Float64Type name="Angle" quantity="Angle" unit="rad" displayUnit="deg"/>
    <Float64Type name="Velocity" quantity="Velocity" unit="m/s"/>
    <Float64Type name="AngularVelocity" quantity="AngularVelocity" unit="rad/s" displayUnit="deg/s"/>
    <Float64Type name="Acceleration" quantity="Acceleration" unit="m/s2"/>
    <Float64Type name="AngularAcceleration" quantity="AngularAcceleration" unit="rad/s2"/>
    <Float64Type name="Force" quantity="Force" unit="N"/>
    <Float64Type name="Torque" quantity="Torque" unit="N.m"/>
    <Float64Type name="Mass" quantity="Mass" unit="kg"/>
    <Float64Type name="Inertia" quantity="MomentOfInertia" unit="kg.m2"/>
    <Float64Type name="LinearDamping" quantity="LinearDampingCoefficient" unit="kg/s"/>
    <Float64Type name="QuadraticDamping" quantity="QuadraticDampingCoefficient" unit="kg/m"/>
    <Float64Type name="RotationalLinearDamping" quantity="RotationalLinearDampingCoefficient" unit="kg.m2/s"/>
    <Float64Type name="RotationalQuadraticDamping" quantity="RotationalQuadraticDampingCoefficient" unit="kg.m2"/>
  </TypeDefinitions>

  <DefaultExperiment startTime="0.0" stopTime="60.0" stepSize="0.01"/>

  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" unit="s" description="simulation time [s]"/>
    <Float64 name="x" valueReference="1" causality="output" variability="continuous" initial="calculated" declaredType="Position" description="x-position in the earth-fixed (NED) frame (state; starts at x0)"/>
    <Float64 name="y" valueReference="2" causality="output" variability="continuous" initial="calculated" declaredType="Position" description="y-position in the earth-fixed frame (state; starts at y0)"/>
    <Float64 name="z" valueReference="3" causality="output" variability="continuous" initial="calculated" declaredType="Position" description="depth, z positive down (state; starts at z0)"/>
    <Float64 name="theta" valueReference="4" causality="output" variability="continuous" initial="calculated" declaredType="Angle" description="pitch angle (state; starts at theta0)"/>
    <Float64 name="psi" valueReference="5" causality="output" variability="continuous" initial="calculated" declaredType="Angle" description="yaw angle (state; starts at psi0)"/>
    <Float64 name="u" valueReference="6" causality="output" variability="continuous" initial="calculated" declaredType="Velocity" description="surge velocity (state; starts at u0)"/>
    <Float64 name="v" valueReference="7" causality="output" variability="continuous" initial="calculated" declaredType="Velocity" description="sway velocity (state; starts at v0)"/>
    <Float64 name="w" valueReference="8" causality="output" variability="continuous" initial="calculated" declaredType="Velocity" description="heave velocity (state; starts at w0)"/>
    <Float64 name="q" valueReference="9" causality="output" variability="continuous" initial="calculated" declaredType="AngularVelocity" description="pitch rate (state; starts at q0)"/>
    <Float64 name="r" valueReference="10" causality="output" variability="continuous" initial="calculated" declaredType="AngularVelocity" description="yaw rate (state; starts at r0)"/>
    <Float64 name="der(x)" valueReference="11" causality="local" variability="continuous" initial="calculated" declaredType="Velocity" derivative="1" description="derivative of x"/>
    <Float64 name="der(y)" valueReference="12" causality="local" variability="continuous" initial="calculated" declaredType="Velocity" derivative="2" description="derivative of y"/>
    <Float64 name="der(z)" valueReference="13" causality="local" variability="continuous" initial="calculated" declaredType="Velocity" derivative="3" description="derivative of z"/>
    <Float64 name="der(theta)" valueReference="14" causality="local" variability="continuous" initial="calculated" declaredType="AngularVelocity" derivative="4" description="derivative of theta"/>
    <Float64 name="der(psi)" valueReference="15" causality="local" variability="continuous" initial="calculated" declaredType="AngularVelocity" derivative="5" description="derivative of psi"/>
    <Float64 name="der(u)" valueReference="16" causality="local" variability="continuous" initial="calculated" declaredType="Acceleration" derivative="6" description="derivative of u"/>
    <Float64 name="der(v)" valueReference="17" causality="local" variability="continuous" initial="calculated" declaredType="Acceleration" derivative="7" description="derivative of v"/>
    <Float64 name="der(w)" valueReference="18" causality="local" variability="continuous" initial="calculated" declaredType="Acceleration" derivative="8" description="derivative of w"/>
    <Float64 name="der(q)" valueReference="19" causality="local" variability="continuous" initial="calculated" declaredType="AngularAcceleration" derivative="9" description="derivative of q"/>
    <Float64 name="der(r)" valueReference="20" causality="local" variability="continuous" initial="calculated" declaredType="AngularAcceleration" derivative="10" description="derivative of r"/>
    <Float64 name="tau_u" valueReference="21" causality="input" variability="continuous" declaredType="Force" start="0.0" description="surge thrust force"/>
    <Float64 name="tau_q" valueReference="22" causality="input" variability="continuous" declaredType="Torque" start="0.0" description="pitch control moment"/>
    <Float64 name="tau_r" valueReference="23" causality="input" variability="continuous" declaredType="Torque" start="0.0" description="yaw control moment"/>
    <Float64 name="tau_d1" valueReference="24" causality="input" variability="continuous" declaredType="Force" start="0.0" description="surge disturbance force"/>
    <Float64 name="tau_d2" valueReference="25" causality="input" variability="continuous" declaredType="Force" start="0.0" description="sway disturbance force"/>
    <Float64 name="tau_d3" valueReference="26" causality="input" variability="continuous" declaredType="Force" start="0.0" description="heave disturbance force"/>
    <Float64 name="tau_d4" valueReference="27" causality="input" variability="continuous" declaredType="Torque" start="0.0" description="pitch disturbance moment"/>
    <Float64 name="tau_d5" valueReference="28" causality="input" variability="continuous" declaredType="Torque" start="0.0" description="yaw disturbance moment"/>
    <Float64 name="M" valueReference="29" causality="parameter" variability="tunable" initial="exact" declaredType="Mass" start="33.68" description="vehicle mass"/>
    <Float64 name="I_yy" valueReference="30" causality="parameter" variability="tunable" initial="exact" declaredType="Inertia" start="3.54" description="pitch moment of inertia"/>
    <Float64 name="I_zz" valueReference="31" causality="parameter" variability="tunable" initial="exact" declaredType="Inertia" start="3.54" description="yaw moment of inertia"/>
    <Float64 name="X_udot" valueReference="32" causality="parameter" variability="tunable" initial="exact" declaredType="Mass" start="-0.93" description="surge added mass"/>
    <Float64 name="Y_vdot" valueReference="33" causality="parameter" variability="tunable" initial="exact" declaredType="Mass" start="-35.5" description="sway added mass"/>
    <Float64 name="Z_wdot" valueReference="34" causality="parameter" variability="tunable" initial="exact" declaredType="Mass" start="-35.5" description="heave added mass"/>
    <Float64 name="M_qdot" valueReference="35" causality="parameter" variability="tunable" initial="exact" declaredType="Inertia" start="-4.88" description="pitch added inertia"/>
    <Float64 name="N_rdot" valueReference="36" causality="parameter" variability="tunable" initial="exact" declaredType="Inertia" start="-4.88" description="yaw added inertia"/>
    <Float64 name="X_u" valueReference="37" causality="parameter" variability="tunable" initial="exact" declaredType="LinearDamping" start="-8.105" description="linear surge damping"/>
    <Float64 name="X_uu" valueReference="38" causality="parameter" variability="tunable" initial="exact" declaredType="QuadraticDamping" start="-3.9" description="quadratic surge damping"/>
    <Float64 name="Y_v" valueReference="39" causality="parameter" variability="tunable" initial="exact" declaredType="LinearDamping" start="-62.025" description="linear sway damping"/>
    <Float64 name="Y_vv" valueReference="40" causality="parameter" variability="tunable" initial="exact" declaredType="QuadraticDamping" start="-131.0" description="quadratic sway damping"/>
    <Float64 name="Z_w" valueReference="41" causality="parameter" variability="tunable" initial="exact" declaredType="LinearDamping" start="-61.701" description="linear heave damping"/>
    <Float64 name="Z_ww" valueReference="42" causality="parameter" variability="tunable" initial="exact" declaredType="QuadraticDamping" start="-131.0" description="quadratic heave damping"/>
    <Float64 name="M_q" valueReference="43" causality="parameter" variability="tunable" initial="exact" declaredType="RotationalLinearDamping" start="-42.637" description="linear pitch damping"/>
    <Float64 name="M_qq" valueReference="44" causality="parameter" variability="tunable" initial="exact" declaredType="RotationalQuadraticDamping" start="-188.0" description="quadratic pitch damping"/>
    <Float64 name="N_r" valueReference="45" causality="parameter" variability="tunable" initial="exact" declaredType="RotationalLinearDamping" start="-48.776" description="linear yaw damping"/>
    <Float64 name="N_rr" valueReference="46" causality="parameter" variability="tunable" initial="exact" declaredType="RotationalQuadraticDamping" start="-94.0" description="quadratic yaw damping"/>
    <Float64 name="W" valueReference="47" causality="parameter" variability="tunable" initial="exact" declaredType="Force" start="330.4" description="weight (= buoyancy), for the restoring moment g4 = BG_z W sin(theta)"/>
    <Float64 name="BG_z" valueReference="48" causality="parameter" variability="tunable" initial="exact" declaredType="Position" start="0.0" description="metacentric height: centre of gravity below the centre of buoyancy (0: g4 = 0)"/>
    <Float64 name="x0" valueReference="49" causality="parameter" variability="fixed" initial="exact" declaredType="Position" start="0.0" description="initial x-position in the earth-fixed (NED) frame"/>
    <Float64 name="y0" valueReference="50" causality="parameter" variability="fixed" initial="exact" declaredType="Position" start="0.0" description="initial y-position in the earth-fixed frame"/>
    <Float64 name="z0" valueReference="51" causality="parameter" variability="fixed" initial="exact" declaredType="Position" start="0.0" description="initial depth, z positive down"/>
    <Float64 name="theta0" valueReference="52" causality="parameter" variability="fixed" initial="exact" declaredType="Angle" start="0.0" description="initial pitch angle"/>
    <Float64 name="psi0" valueReference="53" causality="parameter" variability="fixed" initial="exact" declaredType="Angle" start="0.0" description="initial yaw angle"/>
    <Float64 name="u0" valueReference="54" causality="parameter" variability="fixed" initial="exact" declaredType="Velocity" start="0.0" description="initial surge velocity"/>
    <Float64 name="v0" valueReference="55" causality="parameter" variability="fixed" initial="exact" declaredType="Velocity" start="0.0" description="initial sway velocity"/>
    <Float64 name="w0" valueReference="56" causality="parameter" variability="fixed" initial="exact" declaredType="Velocity" start="0.0" description="initial heave velocity"/>
    <Float64 name="q0" valueReference="57" causality="parameter" variability="fixed" initial="exact" declaredType="AngularVelocity" start="0.0" description="initial pitch rate"/>
    <Float64 name="r0" valueReference="58" causality="parameter" variability="fixed" initial="exact" declaredType="AngularVelocity" start="0.0" description="initial yaw rate"/>
    <Int32 name="n_substeps" valueReference="59" causality="parameter" variability="fixed" initial="exact" start="10" min="1" description="Co-Simulation: classical RK4 substeps per communication step"/>
  </ModelVariables>

  <ModelStructure>
    <Output valueReference="1" dependencies="1"/>
    <Output valueReference="2" dependencies="2"/>
    <Output valueReference="3" dependencies="3"/>
    <Output valueReference="4" dependencies="4"/>
    <Output valueReference="5" dependencies="5"/>
    <Output valueReference="6" dependencies="6"/>
    <Output valueReference="7" dependencies="7"/>
    <Output valueReference="8" dependencies="8"/>
    <Output valueReference="9" dependencies="9"/>
    <Output valueReference="10" dependencies="10"/>
    <ContinuousStateDerivative valueReference="11" dependencies="6 7 8 4 5"/>
    <ContinuousStateDerivative valueReference="12" dependencies="6 7 8 4 5"/>
    <ContinuousStateDerivative valueReference="13" dependencies="6 8 4"/>
    <ContinuousStateDerivative valueReference="14" dependencies="9"/>
    <ContinuousStateDerivative valueReference="15" dependencies="4 10"/>
    <ContinuousStateDerivative valueReference="16" dependencies="6 7 8 9 10 21 24"/>
    <ContinuousStateDerivative valueReference="17" dependencies="6 7 10 25"/>
    <ContinuousStateDerivative valueReference="18" dependencies="6 8 9 26"/>
    <ContinuousStateDerivative valueReference="19" dependencies="4 6 8 9 22 27"/>
    <ContinuousStateDerivative valueReference="20" dependencies="6 7 10 23 28"/>
    <InitialUnknown valueReference="1" dependencies="49"/>
    <InitialUnknown valueReference="2" dependencies="50"/>
    <InitialUnknown valueReference="3" dependencies="51"/>
    <InitialUnknown valueReference="4" dependencies="52"/>
    <InitialUnknown valueReference="5" dependencies="53"/>
    <InitialUnknown valueReference="6" dependencies="54"/>
    <InitialUnknown valueReference="7" dependencies="55"/>
    <InitialUnknown valueReference="8" dependencies="56"/>
    <InitialUnknown valueReference="9" dependencies="57"/>
    <InitialUnknown valueReference="10" dependencies="58"/>
    <InitialUnknown valueReference="11"/>
    <InitialUnknown valueReference="12"/>
    <InitialUnknown valueReference="13"/>
    <InitialUnknown valueReference="14"/>
    <InitialUnknown valueReference="15"/>
    <InitialUnknown valueReference="16"/>
    <InitialUnknown valueReference="17"/>
    <InitialUnknown valueReference="18"/>
    <InitialUnknown valueReference="19"/>
    <InitialUnknown valueReference="20"/>
  </ModelStructure>

</fmiModelDescription>
