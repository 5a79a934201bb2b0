within ;
package AUV5DOF "Reference 5-DOF underactuated AUV (He et al. 2025, Eq. 11, as in fmus/auv5dof/model.c)"

  // Local connectors and unit types, so that the package compiles without the Modelica Standard
  // Library (rumoca); they are the same as Modelica.Blocks.Interfaces.RealInput/RealOutput and
  // Modelica.Units.SI (a tool with the MSL may use those instead: the FMU names do not change).
  connector RealInput = input Real "'input Real' as connector";
  connector RealOutput = output Real "'output Real' as connector";

  package Units "SI types used by the model"
    type Length = Real(final quantity = "Length", final unit = "m");
    type Angle = Real(final quantity = "Angle", final unit = "rad", displayUnit = "deg");
    type Velocity = Real(final quantity = "Velocity", final unit = "m/s");
    type AngularVelocity = Real(final quantity = "AngularVelocity", final unit = "rad/s");
    type Force = Real(final quantity = "Force", final unit = "N");
    type Torque = Real(final quantity = "Torque", final unit = "N.m");
    type Mass = Real(final quantity = "Mass", final unit = "kg");
    type Inertia = Real(final quantity = "MomentOfInertia", final unit = "kg.m2");
    type LinearDamping = Real(final unit = "kg/s");
    type QuadraticDamping = Real(final unit = "kg/m");
    type RotationalLinearDamping = Real(final unit = "kg.m2/s");
    type RotationalQuadraticDamping = Real(final unit = "kg.m2");
  end Units;

  model AUV5DOF "5-DOF underactuated AUV: eta = (x, y, z, theta, psi), nu = (u, v, w, q, r)"
    // Appendix A of the paper (SI)
    parameter Units.Mass M = 33.68 "vehicle mass";
    parameter Units.Inertia I_yy = 3.54 "pitch moment of inertia";
    parameter Units.Inertia I_zz = 3.54 "yaw moment of inertia";
    parameter Units.Mass X_udot = -0.93 "surge added mass";
    parameter Units.Mass Y_vdot = -35.5 "sway added mass";
    parameter Units.Mass Z_wdot = -35.5 "heave added mass";
    parameter Units.Inertia M_qdot = -4.88 "pitch added inertia";
    parameter Units.Inertia N_rdot = -4.88 "yaw added inertia";
    parameter Units.LinearDamping X_u = -8.105 "linear surge damping";
    parameter Units.QuadraticDamping X_uu = -3.9 "quadratic surge damping";
    parameter Units.LinearDamping Y_v = -62.025 "linear sway damping";
    parameter Units.QuadraticDamping Y_vv = -131.0 "quadratic sway damping";
    parameter Units.LinearDamping Z_w = -61.701 "linear heave damping";
    parameter Units.QuadraticDamping Z_ww = -131.0 "quadratic heave damping";
    parameter Units.RotationalLinearDamping M_q = -42.637 "linear pitch damping";
    parameter Units.RotationalQuadraticDamping M_qq = -188.0 "quadratic pitch damping";
    parameter Units.RotationalLinearDamping N_r = -48.776 "linear yaw damping";
    parameter Units.RotationalQuadraticDamping N_rr = -94.0 "quadratic yaw damping";
    parameter Units.Force W = 330.4 "weight (= buoyancy)";
    parameter Units.Length BG_z = 0.0 "metacentric height: g4 = BG_z W sin(theta), 0 = Assumption 1";

    // initial state
    parameter Real eta0[5] = zeros(5) "initial (x, y, z, theta, psi) [m, m, m, rad, rad]";
    parameter Real nu0[5] = zeros(5) "initial (u, v, w, q, r) [m/s, m/s, m/s, rad/s, rad/s]";

    RealInput tau[3] "controls (tau_u [N], tau_q [N.m], tau_r [N.m])";
    RealInput tau_d[5] "disturbances (tau_d1..3 [N], tau_d4..5 [N.m])";
    RealOutput eta[5](start = eta0, each fixed = true) "earth-fixed (x, y, z [m], theta, psi [rad]), z down";
    RealOutput nu[5](start = nu0, each fixed = true) "body-fixed (u, v, w [m/s], q, r [rad/s])";

  protected
    Units.Mass m1 = M - X_udot;
    Units.Mass m2 = M - Y_vdot;
    Units.Mass m3 = M - Z_wdot;
    Units.Inertia m4 = I_yy - M_qdot;
    Units.Inertia m5 = I_zz - N_rdot;
    Real d1 = -X_u - X_uu * abs(nu[1]) "[kg/s]";
    Real d2 = -Y_v - Y_vv * abs(nu[2]) "[kg/s]";
    Real d3 = -Z_w - Z_ww * abs(nu[3]) "[kg/s]";
    Real d4 = -M_q - M_qq * abs(nu[4]) "[kg.m2/s]";
    Real d5 = -N_r - N_rr * abs(nu[5]) "[kg.m2/s]";
    Units.Torque g4 = BG_z * W * sin(eta[4]) "pitch restoring moment";

  equation
    // kinematics: eta = (x, y, z, theta, psi), nu = (u, v, w, q, r)
    der(eta[1]) = nu[1] * cos(eta[5]) * cos(eta[4]) - nu[2] * sin(eta[5]) + nu[3] * cos(eta[5]) * sin(eta[4]);
    der(eta[2]) = nu[1] * sin(eta[5]) * cos(eta[4]) + nu[2] * cos(eta[5]) + nu[3] * sin(eta[5]) * sin(eta[4]);
    der(eta[3]) = -nu[1] * sin(eta[4]) + nu[3] * cos(eta[4]);
    der(eta[4]) = nu[4];
    der(eta[5]) = nu[5] / cos(eta[4]);
    // kinetics
    m1 * der(nu[1]) = m2 * nu[2] * nu[5] - m3 * nu[3] * nu[4] - d1 * nu[1] + tau[1] + tau_d[1];
    m2 * der(nu[2]) = -m1 * nu[1] * nu[5] - d2 * nu[2] + tau_d[2];
    m3 * der(nu[3]) = m1 * nu[1] * nu[4] - d3 * nu[3] + tau_d[3];
    m4 * der(nu[4]) = (m3 - m1) * nu[1] * nu[3] - d4 * nu[4] - g4 + tau[2] + tau_d[4];
    m5 * der(nu[5]) = (m1 - m2) * nu[1] * nu[2] - d5 * nu[5] + tau[3] + tau_d[5];
    annotation (experiment(StartTime = 0, StopTime = 60, Interval = 0.01, Tolerance = 1e-8));
  end AUV5DOF;

  model AUV5DOFTest "AUV5DOF driven by functions of time with a pitch and yaw PD (open-loop pitch is unstable)"
    parameter Real k_theta = 40 "pitch PD: proportional gain [N.m/rad]";
    parameter Real d_theta = 10 "pitch PD: derivative gain [N.m.s/rad]";
    parameter Real k_psi = 20 "yaw PD: proportional gain [N.m/rad]";
    parameter Real d_psi = 10 "yaw PD: derivative gain [N.m.s/rad]";
    AUV5DOF auv(eta0 = {0, 0, 1, 0, 0}, nu0 = {0.5, 0, 0, 0, 0});
    Real theta_ref = 0.1 * sin(0.2 * time) "[rad]";
    Real psi_ref = 0.5 * sin(0.1 * time) "[rad]";
  equation
    auv.tau[1] = 20 + 5 * sin(0.3 * time);
    auv.tau[2] = k_theta * (theta_ref - auv.eta[4]) - d_theta * auv.nu[4];
    auv.tau[3] = k_psi * (psi_ref - auv.eta[5]) - d_psi * auv.nu[5];
    auv.tau_d[1] = 2 * sin(0.5 * time);
    auv.tau_d[2] = 3 * cos(0.4 * time);
    auv.tau_d[3] = 1.5 * sin(0.7 * time);
    auv.tau_d[4] = 0.5 * sin(0.6 * time);
    auv.tau_d[5] = 0.4 * cos(0.5 * time);
    annotation (experiment(StartTime = 0, StopTime = 60, Interval = 0.01, Tolerance = 1e-8));
  end AUV5DOFTest;
end AUV5DOF;
