<?xml version="1.0"?>
<!--
  quad450: a 450 mm-class X quadrotor (DJI Flame Wheel F450-type frame, MT2212-class
  920 KV motors on 3S, 9x5 propellers, 1.0 kg all-up), written for bee-sitl.

  Every figure and where it comes from is in docs/airframe.md. In short:
    mass 1.0 kg; motor axes 0.225 m from the centre (450 mm wheelbase), rotor plane
    0.025 m above the CG; inertia from a box body plus four point-mass rotor
    assemblies; rotor thrust T = kT w^2 and drag torque Q = kQ w^2 from the UIUC static
    coefficients of a 9x5 propeller (CT = 0.1099, CP = 0.0402); rotor speed follows the
    ESC command with a first-order lag (30 ms); linear rotor drag plus quadratic body drag.

  Frames: JSBSim structural frame for locations (x aft, y right, z up, metres);
  forces and moments in the body frame (x forward, y right, z down).

  Rotors are not JSBSim engines: each rotor is an <external_reactions> force whose
  magnitude is kT w^2, and the four drag torques are one body-z moment. The rotor speeds
  w come from systems/quad450-rotors.xml, the motor commands from
  systems/quad450-autopilot.xml (ArduCopter-style cascade). Why not <propulsion>: the
  electric-engine + propeller-table path is slow (the F450 example shipped with JSBSim
  costs ~6.7 us per step; this model's physics without the controller ~1.7 us), and a
  static rotor's thrust is what kT w^2 already says.

  The planet is a non-rotating sphere with standard gravity at its surface so that the
  local NED frame used by bee-sitl is an inertial frame with a flat-enough floor
  (curvature drop over 30 m: 0.07 mm).
-->
<fdm_config name="quad450" version="2.0" release="BETA">

  <fileheader>
    <author>bee-sitl</author>
    <filecreationdate>2025-01-01</filecreationdate>
    <version>1.0</version>
    <description>450 mm-class X quadrotor, 1.0 kg, ArduCopter-style controller in the FCS</description>
    <note>Motor numbering and spin as ArduCopter QuadX: 1 front-right CCW, 2 back-left CCW,
      3 front-left CW, 4 back-right CW.</note>
  </fileheader>

  <planet name="bee-flat">
    <!-- Sphere of the WGS84 equatorial radius, no rotation (no Coriolis, no centrifugal
         term), GM chosen so that gravity at the surface is 9.80665 m/s^2 exactly. -->
    <semimajor_axis unit="M"> 6378137.0 </semimajor_axis>
    <semiminor_axis unit="M"> 6378137.0 </semiminor_axis>
    <rotation_rate unit="RAD/SEC"> 0.0 </rotation_rate>
    <GM unit="FT3/SEC2"> 1.4088458419742152e16 </GM>
    <J2> 0.0 </J2>
  </planet>

  <metrics>
    <!-- Reference figures only; drag is defined per body axis below, not through these. -->
    <wingarea unit="M2"> 0.0198 </wingarea>   <!-- body box 0.18 x 0.11 m -->
    <wingspan unit="M"> 0.45 </wingspan>      <!-- motor-to-motor diagonal -->
    <chord unit="M"> 0.18 </chord>
    <location name="AERORP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="VRP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </metrics>

  <mass_balance>
    <!-- 0.74 kg body (frame plates, battery, electronics) as a 0.18 x 0.11 x 0.04 m box,
         plus 4 x 0.065 kg rotor assemblies (55 g motor + 10 g prop) at
         (+-0.1591, +-0.1591, +0.025) m. -->
    <ixx unit="KG*M2"> 0.007589 </ixx>
    <iyy unit="KG*M2"> 0.008840 </iyy>
    <izz unit="KG*M2"> 0.015907 </izz>
    <ixy unit="KG*M2"> 0.0 </ixy>
    <ixz unit="KG*M2"> 0.0 </ixz>
    <iyz unit="KG*M2"> 0.0 </iyz>
    <emptywt unit="KG"> 1.0 </emptywt>
    <location name="CG" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <!-- Four landing-gear feet 0.08 m below the CG, plus the four motor bells so that a
         vehicle that tips over rests on its arms instead of sinking through the floor.
         Springs are stiff (1.2 mm static deflection on the four feet) and over-damped
         (zeta = 4 x 60 / (2 sqrt(4 x 2000 x 1.0)) = 1.3), so the vehicle sits still on the
         floor before takeoff and after landing, without a bounce. -->
    <contact type="STRUCTURE" name="FOOT_FR">
      <location unit="M"> <x> -0.10 </x> <y> 0.10 </y> <z> -0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="FOOT_BL">
      <location unit="M"> <x> 0.10 </x> <y> -0.10 </y> <z> -0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="FOOT_FL">
      <location unit="M"> <x> -0.10 </x> <y> -0.10 </y> <z> -0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="FOOT_BR">
      <location unit="M"> <x> 0.10 </x> <y> 0.10 </y> <z> -0.08 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="MOTOR_1">
      <location unit="M"> <x> -0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="MOTOR_2">
      <location unit="M"> <x> 0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="MOTOR_3">
      <location unit="M"> <x> -0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
    <contact type="STRUCTURE" name="MOTOR_4">
      <location unit="M"> <x> 0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
      <damping_coeff_rebound unit="N/M/SEC"> 60 </damping_coeff_rebound>
    </contact>
  </ground_reactions>

  <!-- Controller first, rotors second: the rotors integrate the command computed this step. -->
  <system file="quad450-autopilot"/>
  <system file="quad450-rotors"/>

  <external_reactions>
    <!-- Rotor thrust along body -z at each motor, magnitude kT w^2 converted N -> lbf. -->
    <force name="rotor1" frame="BODY">
      <function>
        <product>
          <property>rotor/param/kt-N_per_rad2ps2</property>
          <property>rotor/m1/omega-rad_sec</property>
          <property>rotor/m1/omega-rad_sec</property>
          <value> 0.22480894387 </value>
        </product>
      </function>
      <location unit="M"> <x> -0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor2" frame="BODY">
      <function>
        <product>
          <property>rotor/param/kt-N_per_rad2ps2</property>
          <property>rotor/m2/omega-rad_sec</property>
          <property>rotor/m2/omega-rad_sec</property>
          <value> 0.22480894387 </value>
        </product>
      </function>
      <location unit="M"> <x> 0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor3" frame="BODY">
      <function>
        <product>
          <property>rotor/param/kt-N_per_rad2ps2</property>
          <property>rotor/m3/omega-rad_sec</property>
          <property>rotor/m3/omega-rad_sec</property>
          <value> 0.22480894387 </value>
        </product>
      </function>
      <location unit="M"> <x> -0.1591 </x> <y> -0.1591 </y> <z> 0.025 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>
    <force name="rotor4" frame="BODY">
      <function>
        <product>
          <property>rotor/param/kt-N_per_rad2ps2</property>
          <property>rotor/m4/omega-rad_sec</property>
          <property>rotor/m4/omega-rad_sec</property>
          <value> 0.22480894387 </value>
        </product>
      </function>
      <location unit="M"> <x> 0.1591 </x> <y> 0.1591 </y> <z> 0.025 </z> </location>
      <direction> <x> 0 </x> <y> 0 </y> <z> -1 </z> </direction>
    </force>

    <!-- Rotor drag torque reacts on the body: a CCW rotor (1, 2) pushes the body clockwise
         seen from above, i.e. +yaw (body +z); CW rotors (3, 4) push -yaw. N m -> lbf ft. -->
    <moment name="rotor-drag-torque" frame="BODY">
      <function>
        <product>
          <property>rotor/param/kq-Nm_per_rad2ps2</property>
          <value> 0.73756214927 </value>
          <difference>
            <sum>
              <product><property>rotor/m1/omega-rad_sec</property><property>rotor/m1/omega-rad_sec</property></product>
              <product><property>rotor/m2/omega-rad_sec</property><property>rotor/m2/omega-rad_sec</property></product>
            </sum>
            <sum>
              <product><property>rotor/m3/omega-rad_sec</property><property>rotor/m3/omega-rad_sec</property></product>
              <product><property>rotor/m4/omega-rad_sec</property><property>rotor/m4/omega-rad_sec</property></product>
            </sum>
          </difference>
        </product>
      </function>
      <direction> <x> 0 </x> <y> 0 </y> <z> 1 </z> </direction>
    </moment>
  </external_reactions>

  <aerodynamics>
    <!-- Body-axis drag: a linear rotor ("H-force") term on the horizontal axes plus
         quadratic body/frame drag, F = -(k u + 0.5 rho CdA |u| u). The body velocity is
         the air-relative one, so JSBSim's wind and gusts (FGWinds) push the vehicle; still
         air by default. Units are converted ft/s -> m/s and N -> lbf inside the functions. -->
    <!-- linear rotor drag, N per m/s of body-horizontal speed -->
    <property value="0.30"> aero/param/k-lin-xy-N_per_mps </property>
    <!-- 0.5 * 1.225 kg/m^3 * CdA: CdA = 0.015 m^2 sideways/forwards, 0.05 m^2 vertically -->
    <property value="0.0091875"> aero/param/half-rho-cda-x-kg_per_m </property>
    <property value="0.0091875"> aero/param/half-rho-cda-y-kg_per_m </property>
    <property value="0.030625"> aero/param/half-rho-cda-z-kg_per_m </property>
    <axis name="X">
      <function name="aero/force/drag-x-lbs">
        <description>Drag along body x</description>
        <product>
          <value> -0.22480894387 </value>
          <sum>
            <product>
              <property>aero/param/k-lin-xy-N_per_mps</property>
              <property>velocities/u-aero-fps</property>
              <value> 0.3048 </value>
            </product>
            <product>
              <property>aero/param/half-rho-cda-x-kg_per_m</property>
              <abs><property>velocities/u-aero-fps</property></abs>
              <property>velocities/u-aero-fps</property>
              <value> 0.09290304 </value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/force/drag-y-lbs">
        <description>Drag along body y</description>
        <product>
          <value> -0.22480894387 </value>
          <sum>
            <product>
              <property>aero/param/k-lin-xy-N_per_mps</property>
              <property>velocities/v-aero-fps</property>
              <value> 0.3048 </value>
            </product>
            <product>
              <property>aero/param/half-rho-cda-y-kg_per_m</property>
              <abs><property>velocities/v-aero-fps</property></abs>
              <property>velocities/v-aero-fps</property>
              <value> 0.09290304 </value>
            </product>
          </sum>
        </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/force/drag-z-lbs">
        <description>Drag along body z (rotor disks and body seen from above)</description>
        <product>
          <value> -0.22480894387 </value>
          <property>aero/param/half-rho-cda-z-kg_per_m</property>
          <abs><property>velocities/w-aero-fps</property></abs>
          <property>velocities/w-aero-fps</property>
          <value> 0.09290304 </value>
        </product>
      </function>
    </axis>
  </aerodynamics>

</fdm_config>
