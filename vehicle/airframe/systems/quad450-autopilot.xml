<?xml version="1.0"?>
<!--
  quad450 flight controller: the ArduCopter GUIDED-mode cascade, in SI units.

    velocity target (NED)  ──PI──►  acceleration target (vector-limited by ANGLE_MAX)
      ──► lean angles (ArduCopter accel_to_lean_angles) ──P──► euler-rate targets
      ──► body-rate targets ──PID──► roll/pitch/yaw demands ──► X-quad mixer ──► rotor/m<i>/cmd
    height target ──P──► climb-rate target (clipped) ──P──► vertical-acceleration target
      ──PI on measured vertical acceleration + hover throttle──► throttle ──► angle boost ──► mixer
    yaw target ──P──► yaw-rate target (slew-limited) ──► body rates (above)

  Everything here runs in C++ inside JSBSim's flight-control system, so Python only writes a
  handful of command properties once per control period (vehicle/controller.py). The
  position/velocity/altitude loops run every 3rd physics step (execrate="3": 87 Hz at the
  default 260 Hz physics rate, far above their ~0.5 Hz bandwidth; ArduCopter runs them at
  its main-loop rate); attitude, rate and mixer run every step. See docs/airframe.md for
  why, with the measurements.

  Command properties (written by vehicle/controller.py):
    ap/armed            1 armed, 0 disarmed (motors stopped)
    ap/landed           1 on the ground: integrators held at 0, motors at ground idle
    ap/zmode            0 hold ap/cmd/height-m, 1 climb at ap/cmd/climb-mps (landing)
    ap/cmd/vn-mps, ap/cmd/ve-mps   horizontal velocity target, NED, m/s
    ap/cmd/height-m     height of the CG above the floor, m (positive up)
    ap/cmd/climb-mps    climb-rate target, m/s (positive up)
    ap/cmd/yaw-rad      yaw (heading) target, rad
    ap/ext/enable       1: the motors follow ap/ext/m1..m4 (ESC commands in [0, 1], ArduCopter
                        order), not the mixer; written by Quadrotor.set_motor_commands
  Gains and limits ap/param/* are SI versions of the ArduPilot-named parameters in
  vehicle/params/quad450.parm (the defaults below are the same values; a test checks it).
  Self-integrating states ap/state/* are plain properties, so a reset can set them.
-->
<system name="quad450-autopilot">

  <!-- commands -->
  <property value="0"> ap/armed </property>
  <property value="1"> ap/landed </property>
  <property value="0"> ap/zmode </property>
  <property value="0.0"> ap/cmd/vn-mps </property>
  <property value="0.0"> ap/cmd/ve-mps </property>
  <property value="1.5"> ap/cmd/height-m </property>
  <property value="0.0"> ap/cmd/climb-mps </property>
  <property value="0.0"> ap/cmd/yaw-rad </property>
  <!-- external motors (ArduPilot SITL): ESC commands in [0, 1] that bypass the controller -->
  <property value="0"> ap/ext/enable </property>
  <property value="0.0"> ap/ext/m1 </property>
  <property value="0.0"> ap/ext/m2 </property>
  <property value="0.0"> ap/ext/m3 </property>
  <property value="0.0"> ap/ext/m4 </property>

  <!-- parameters (SI); names follow the ArduPilot parameter each comes from -->
  <property value="2.0"> ap/param/psc_velxy_p </property>     <!-- 1/s -->
  <property value="1.0"> ap/param/psc_velxy_i </property>     <!-- 1/s^2 -->
  <property value="10.0"> ap/param/psc_velxy_imax </property> <!-- m/s^2 -->
  <property value="1.0"> ap/param/psc_posz_p </property>      <!-- 1/s -->
  <property value="5.0"> ap/param/psc_velz_p </property>      <!-- 1/s -->
  <property value="0.05"> ap/param/psc_accz_p </property>     <!-- throttle per m/s^2 -->
  <property value="0.1"> ap/param/psc_accz_i </property>      <!-- throttle per m/s -->
  <property value="0.8"> ap/param/psc_accz_imax </property>   <!-- throttle -->
  <property value="2.5"> ap/param/wpnav_speed_up </property>  <!-- m/s -->
  <property value="1.5"> ap/param/wpnav_speed_dn </property>  <!-- m/s -->
  <property value="0.5235987756"> ap/param/angle_max </property>   <!-- rad -->
  <property value="0.375"> ap/param/mot_thst_hover </property>
  <property value="0.15"> ap/param/mot_spin_min </property>
  <property value="0.10"> ap/param/mot_spin_arm </property>
  <property value="6.0"> ap/param/atc_ang_rll_p </property>   <!-- 1/s -->
  <property value="6.0"> ap/param/atc_ang_pit_p </property>   <!-- 1/s -->
  <property value="4.5"> ap/param/atc_ang_yaw_p </property>   <!-- 1/s -->
  <property value="1.0471975512"> ap/param/atc_slew_yaw </property>  <!-- rad/s -->
  <property value="0.135"> ap/param/atc_rat_rll_p </property>
  <property value="0.135"> ap/param/atc_rat_rll_i </property>
  <property value="0.0036"> ap/param/atc_rat_rll_d </property>
  <property value="0.135"> ap/param/atc_rat_pit_p </property>
  <property value="0.135"> ap/param/atc_rat_pit_i </property>
  <property value="0.0036"> ap/param/atc_rat_pit_d </property>
  <property value="0.8"> ap/param/atc_rat_yaw_p </property>
  <property value="0.08"> ap/param/atc_rat_yaw_i </property>
  <property value="0.0"> ap/param/atc_rat_yaw_d </property>

  <!-- GUIDED velocity shaping (AC_PosControl, AC_AttitudeControl input shaping) -->
  <property value="1.0"> ap/param/bee_guid_shape </property>  <!-- 1: ArduCopter's GUIDED shaping; 0: velocity PI only (BEE_GUID_SHAPE) -->
  <property value="2.5"> ap/param/wpnav_accel </property>  <!-- m/s^2 (WPNAV_ACCEL) -->
  <property value="10.0"> ap/param/wpnav_speed </property>  <!-- m/s (WPNAV_SPEED) -->
  <property value="5.0"> ap/param/psc_jerk_xy </property>  <!-- m/s^3 (PSC_JERK_XY) -->
  <property value="1.0"> ap/param/psc_posxy_p </property>  <!-- 1/s (PSC_POSXY_P) -->
  <property value="0.25"> ap/param/psc_velxy_d </property>  <!-- s (PSC_VELXY_D) -->
  <property value="5.0"> ap/param/psc_velxy_flte </property>  <!-- Hz (PSC_VELXY_FLTE) -->
  <property value="5.0"> ap/param/psc_velxy_fltd </property>  <!-- Hz (PSC_VELXY_FLTD) -->
  <property value="0.1"> ap/param/atc_input_tc </property>  <!-- s (ATC_INPUT_TC) -->
  <property value="19.198621771937624"> ap/param/atc_accel_r_max </property>  <!-- rad/s^2 (ATC_ACCEL_R_MAX) -->
  <property value="19.198621771937624"> ap/param/atc_accel_p_max </property>  <!-- rad/s^2 (ATC_ACCEL_P_MAX) -->

  <!-- shaping states: desired position error, velocity, acceleration; filtered velocity
       error and derivative; attitude target with its rate and acceleration -->
  <property value="0.0"> ap/shape/perr-n </property>
  <property value="0.0"> ap/shape/perr-e </property>
  <property value="0.0"> ap/shape/vn </property>
  <property value="0.0"> ap/shape/ve </property>
  <property value="0.0"> ap/shape/an </property>
  <property value="0.0"> ap/shape/ae </property>
  <property value="0.0"> ap/pid/ef-n </property>
  <property value="0.0"> ap/pid/ef-e </property>
  <property value="0.0"> ap/pid/df-n </property>
  <property value="0.0"> ap/pid/df-e </property>
  <property value="0.0"> ap/cm/roll </property>
  <property value="0.0"> ap/cm/roll-rate </property>
  <property value="0.0"> ap/cm/roll-acc </property>
  <property value="0.0"> ap/cm/pitch </property>
  <property value="0.0"> ap/cm/pitch-rate </property>
  <property value="0.0"> ap/cm/pitch-acc </property>

  <!-- integrator states -->
  <property value="0.0"> ap/state/i-vn </property>
  <property value="0.0"> ap/state/i-ve </property>
  <property value="0.0"> ap/state/i-accz </property>
  <property value="1.0"> ap/state/acc-scale </property>

  <channel name="position controller" execrate="3">

    <!-- desired position, kept as the error p_des - p: it moves with the desired velocity and acceleration, against the measured velocity -->
    <fcs_function name="ap/shape/perr-n-raw">
      <function><sum><property>ap/shape/perr-n</property><product><property>simulation/channel-dt</property><sum><property>ap/shape/vn</property><product><value> 0.5 </value><property>ap/shape/an</property><property>simulation/channel-dt</property></product></sum></product><product><value> -0.3048 </value><property>velocities/v-north-fps</property><property>simulation/channel-dt</property></product></sum></function>
    </fcs_function>
    <fcs_function name="ap/shape/perr-e-raw">
      <function><sum><property>ap/shape/perr-e</property><product><property>simulation/channel-dt</property><sum><property>ap/shape/ve</property><product><value> 0.5 </value><property>ap/shape/ae</property><property>simulation/channel-dt</property></product></sum></product><product><value> -0.3048 </value><property>velocities/v-east-fps</property><property>simulation/channel-dt</property></product></sum></function>
    </fcs_function>
    <fcs_function name="ap/shape/perr-len-raw">
      <function><max><value> 1e-09 </value><sqrt><sum><product><property>ap/shape/perr-n-raw</property><property>ap/shape/perr-n-raw</property></product><product><property>ap/shape/perr-e-raw</property><property>ap/shape/perr-e-raw</property></product></sum></sqrt></max></function>
    </fcs_function>
    <!-- the position error whose correction is WPNAV_SPEED (inverse of the square-root controller) -->
    <fcs_function name="ap/shape/perr-max">
      <function><ifthen><gt><product><property>ap/param/psc_posxy_p</property><quotient><property>ap/param/wpnav_accel</property><product><property>ap/param/psc_posxy_p</property><property>ap/param/psc_posxy_p</property></product></quotient></product><property>ap/param/wpnav_speed</property></gt><quotient><property>ap/param/wpnav_speed</property><property>ap/param/psc_posxy_p</property></quotient><sum><quotient><product><property>ap/param/wpnav_speed</property><property>ap/param/wpnav_speed</property></product><product><value> 2.0 </value><property>ap/param/wpnav_accel</property></product></quotient><quotient><property>ap/param/wpnav_accel</property><product><value> 2.0 </value><property>ap/param/psc_posxy_p</property><property>ap/param/psc_posxy_p</property></product></quotient></sum></ifthen></function>
    </fcs_function>
    <fcs_function name="ap/shape/perr-n-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><product><property>ap/shape/perr-n-raw</property><min><value> 1.0 </value><quotient><property>ap/shape/perr-max</property><property>ap/shape/perr-len-raw</property></quotient></min></product></ifthen></function>
      <output>ap/shape/perr-n</output>
    </fcs_function>
    <fcs_function name="ap/shape/perr-e-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><product><property>ap/shape/perr-e-raw</property><min><value> 1.0 </value><quotient><property>ap/shape/perr-max</property><property>ap/shape/perr-len-raw</property></quotient></min></product></ifthen></function>
      <output>ap/shape/perr-e</output>
    </fcs_function>
    <!-- desired velocity integrates the desired acceleration -->
    <fcs_function name="ap/shape/vn-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><sum><property>ap/shape/vn</property><product><property>ap/shape/an</property><property>simulation/channel-dt</property></product></sum></ifthen></function>
      <output>ap/shape/vn</output>
    </fcs_function>
    <fcs_function name="ap/shape/ve-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><sum><property>ap/shape/ve</property><product><property>ap/shape/ae</property><property>simulation/channel-dt</property></product></sum></ifthen></function>
      <output>ap/shape/ve</output>
    </fcs_function>
    <!-- velocity shaping: the desired acceleration heads for min(KPa |e|, WPNAV_ACCEL) along the error e = target - desired velocity, KPa = PSC_JERK_XY / WPNAV_ACCEL, changing by at most PSC_JERK_XY per second -->
    <fcs_function name="ap/shape/ev-n">
      <function><difference><property>ap/cmd/vn-mps</property><property>ap/shape/vn</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/shape/ev-e">
      <function><difference><property>ap/cmd/ve-mps</property><property>ap/shape/ve</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/shape/ev-len">
      <function><max><value> 1e-09 </value><sqrt><sum><product><property>ap/shape/ev-n</property><property>ap/shape/ev-n</property></product><product><property>ap/shape/ev-e</property><property>ap/shape/ev-e</property></product></sum></sqrt></max></function>
    </fcs_function>
    <fcs_function name="ap/shape/acc-gain">
      <function><min><quotient><property>ap/param/psc_jerk_xy</property><property>ap/param/wpnav_accel</property></quotient><quotient><property>ap/param/wpnav_accel</property><property>ap/shape/ev-len</property></quotient></min></function>
    </fcs_function>
    <fcs_function name="ap/shape/da-n">
      <function><difference><product><property>ap/shape/ev-n</property><property>ap/shape/acc-gain</property></product><property>ap/shape/an</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/shape/da-e">
      <function><difference><product><property>ap/shape/ev-e</property><property>ap/shape/acc-gain</property></product><property>ap/shape/ae</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/shape/da-scale">
      <function><min><value> 1.0 </value><quotient><product><property>ap/param/psc_jerk_xy</property><property>simulation/channel-dt</property></product><max><value> 1e-12 </value><sqrt><sum><product><property>ap/shape/da-n</property><property>ap/shape/da-n</property></product><product><property>ap/shape/da-e</property><property>ap/shape/da-e</property></product></sum></sqrt></max></quotient></min></function>
    </fcs_function>
    <fcs_function name="ap/shape/an-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><sum><property>ap/shape/an</property><product><property>ap/shape/da-n</property><property>ap/shape/da-scale</property></product></sum></ifthen></function>
      <output>ap/shape/an</output>
    </fcs_function>
    <fcs_function name="ap/shape/ae-upd">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><sum><property>ap/shape/ae</property><product><property>ap/shape/da-e</property><property>ap/shape/da-scale</property></product></sum></ifthen></function>
      <output>ap/shape/ae</output>
    </fcs_function>
    <!-- position P (PSC_POSXY_P), square-root shaped beyond WPNAV_ACCEL / P^2 -->
    <fcs_function name="ap/pos/err-len">
      <function><max><value> 1e-09 </value><sqrt><sum><product><property>ap/shape/perr-n</property><property>ap/shape/perr-n</property></product><product><property>ap/shape/perr-e</property><property>ap/shape/perr-e</property></product></sum></sqrt></max></function>
    </fcs_function>
    <fcs_function name="ap/pos/gain">
      <function><ifthen><gt><property>ap/pos/err-len</property><quotient><property>ap/param/wpnav_accel</property><product><property>ap/param/psc_posxy_p</property><property>ap/param/psc_posxy_p</property></product></quotient></gt><quotient><sqrt><product><value> 2.0 </value><property>ap/param/wpnav_accel</property><difference><property>ap/pos/err-len</property><product><value> 0.5 </value><quotient><property>ap/param/wpnav_accel</property><product><property>ap/param/psc_posxy_p</property><property>ap/param/psc_posxy_p</property></product></quotient></product></difference></product></sqrt><property>ap/pos/err-len</property></quotient><property>ap/param/psc_posxy_p</property></ifthen></function>
    </fcs_function>
    <!-- velocity error: desired velocity + position correction - measured (BEE_GUID_SHAPE 0: target - measured) -->
    <fcs_function name="ap/vel/err-n">
      <function><ifthen><property>ap/param/bee_guid_shape</property><sum><property>ap/shape/vn</property><product><property>ap/pos/gain</property><property>ap/shape/perr-n</property></product><product><value> -0.3048 </value><property>velocities/v-north-fps</property></product></sum><difference><property>ap/cmd/vn-mps</property><product><property>velocities/v-north-fps</property><value> 0.3048 </value></product></difference></ifthen></function>
    </fcs_function>
    <fcs_function name="ap/vel/err-e">
      <function><ifthen><property>ap/param/bee_guid_shape</property><sum><property>ap/shape/ve</property><product><property>ap/pos/gain</property><property>ap/shape/perr-e</property></product><product><value> -0.3048 </value><property>velocities/v-east-fps</property></product></sum><difference><property>ap/cmd/ve-mps</property><product><property>velocities/v-east-fps</property><value> 0.3048 </value></product></difference></ifthen></function>
    </fcs_function>
    <!-- PSC_VELXY_FLTE / _FLTD low-pass factors -->
    <fcs_function name="ap/pid/alpha-e">
      <function><quotient><property>simulation/channel-dt</property><sum><property>simulation/channel-dt</property><quotient><value> 1.0 </value><product><value> 6.283185307179586 </value><property>ap/param/psc_velxy_flte</property></product></quotient></sum></quotient></function>
    </fcs_function>
    <fcs_function name="ap/pid/alpha-d">
      <function><quotient><property>simulation/channel-dt</property><sum><property>simulation/channel-dt</property><quotient><value> 1.0 </value><product><value> 6.283185307179586 </value><property>ap/param/psc_velxy_fltd</property></product></quotient></sum></quotient></function>
    </fcs_function>
    <fcs_function name="ap/pid/step-n">
      <function><product><property>ap/pid/alpha-e</property><difference><property>ap/vel/err-n</property><property>ap/pid/ef-n</property></difference></product></function>
    </fcs_function>
    <fcs_function name="ap/pid/ef-n-upd">
      <function><sum><property>ap/pid/ef-n</property><property>ap/pid/step-n</property></sum></function>
      <output>ap/pid/ef-n</output>
    </fcs_function>
    <fcs_function name="ap/pid/df-n-upd">
      <function><sum><property>ap/pid/df-n</property><product><property>ap/pid/alpha-d</property><difference><quotient><property>ap/pid/step-n</property><max><value> 1e-09 </value><property>simulation/channel-dt</property></max></quotient><property>ap/pid/df-n</property></difference></product></sum></function>
      <output>ap/pid/df-n</output>
    </fcs_function>
    <fcs_function name="ap/pid/step-e">
      <function><product><property>ap/pid/alpha-e</property><difference><property>ap/vel/err-e</property><property>ap/pid/ef-e</property></difference></product></function>
    </fcs_function>
    <fcs_function name="ap/pid/ef-e-upd">
      <function><sum><property>ap/pid/ef-e</property><property>ap/pid/step-e</property></sum></function>
      <output>ap/pid/ef-e</output>
    </fcs_function>
    <fcs_function name="ap/pid/df-e-upd">
      <function><sum><property>ap/pid/df-e</property><product><property>ap/pid/alpha-d</property><difference><quotient><property>ap/pid/step-e</property><max><value> 1e-09 </value><property>simulation/channel-dt</property></max></quotient><property>ap/pid/df-e</property></difference></product></sum></function>
      <output>ap/pid/df-e</output>
    </fcs_function>
    <!-- PSC_VELXY_I integrators on the filtered error: clipped to +-IMAX, frozen while the acceleration demand is limited by ANGLE_MAX, zero on the ground -->
    <fcs_function name="ap/vel/i-n-update">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><max><product><value> -1.0 </value><property>ap/param/psc_velxy_imax</property></product><min><property>ap/param/psc_velxy_imax</property><sum><property>ap/state/i-vn</property><ifthen><lt><property>ap/state/acc-scale</property><value> 0.999999 </value></lt><value> 0.0 </value><product><property>ap/param/psc_velxy_i</property><ifthen><property>ap/param/bee_guid_shape</property><property>ap/pid/ef-n</property><property>ap/vel/err-n</property></ifthen><property>simulation/channel-dt</property></product></ifthen></sum></min></max></ifthen></function>
      <output>ap/state/i-vn</output>
    </fcs_function>
    <fcs_function name="ap/vel/i-e-update">
      <function><ifthen><property>ap/landed</property><value> 0.0 </value><max><product><value> -1.0 </value><property>ap/param/psc_velxy_imax</property></product><min><property>ap/param/psc_velxy_imax</property><sum><property>ap/state/i-ve</property><ifthen><lt><property>ap/state/acc-scale</property><value> 0.999999 </value></lt><value> 0.0 </value><product><property>ap/param/psc_velxy_i</property><ifthen><property>ap/param/bee_guid_shape</property><property>ap/pid/ef-e</property><property>ap/vel/err-e</property></ifthen><property>simulation/channel-dt</property></product></ifthen></sum></min></max></ifthen></function>
      <output>ap/state/i-ve</output>
    </fcs_function>
    <!-- unlimited acceleration demand, m/s^2 NED: the velocity PID plus the desired acceleration as feedforward -->
    <fcs_function name="ap/acc/n-raw">
      <function><ifthen><property>ap/param/bee_guid_shape</property><sum><product><property>ap/param/psc_velxy_p</property><property>ap/pid/ef-n</property></product><property>ap/state/i-vn</property><product><property>ap/param/psc_velxy_d</property><property>ap/pid/df-n</property></product><property>ap/shape/an</property></sum><sum><product><property>ap/param/psc_velxy_p</property><property>ap/vel/err-n</property></product><property>ap/state/i-vn</property></sum></ifthen></function>
    </fcs_function>
    <fcs_function name="ap/acc/e-raw">
      <function><ifthen><property>ap/param/bee_guid_shape</property><sum><product><property>ap/param/psc_velxy_p</property><property>ap/pid/ef-e</property></product><property>ap/state/i-ve</property><product><property>ap/param/psc_velxy_d</property><property>ap/pid/df-e</property></product><property>ap/shape/ae</property></sum><sum><product><property>ap/param/psc_velxy_p</property><property>ap/vel/err-e</property></product><property>ap/state/i-ve</property></sum></ifthen></function>
    </fcs_function>

    <!-- vector limit |a| <= g tan(ANGLE_MAX), keeping the direction -->
    <fcs_function name="ap/acc/scale">
      <function>
        <min>
          <value> 1.0 </value>
          <quotient>
            <product><value> 9.80665 </value><tan><property>ap/param/angle_max</property></tan></product>
            <max>
              <value> 1e-9 </value>
              <pow>
                <sum>
                  <product><property>ap/acc/n-raw</property><property>ap/acc/n-raw</property></product>
                  <product><property>ap/acc/e-raw</property><property>ap/acc/e-raw</property></product>
                </sum>
                <value> 0.5 </value>
              </pow>
            </max>
          </quotient>
        </min>
      </function>
      <output>ap/state/acc-scale</output>
    </fcs_function>

    <!-- accelerations rotated into the heading frame and turned into lean angles, as
         ArduCopter's accel_to_lean_angles: pitch = atan(-a_fwd/g),
         roll = atan(a_right cos(pitch)/g) -->
    <fcs_function name="ap/att/pitch-cmd-rad">
      <function>
        <atan>
          <quotient>
            <product>
              <value> -1.0 </value>
              <property>ap/state/acc-scale</property>
              <sum>
                <product><property>ap/acc/n-raw</property><cos><property>attitude/psi-rad</property></cos></product>
                <product><property>ap/acc/e-raw</property><sin><property>attitude/psi-rad</property></sin></product>
              </sum>
            </product>
            <value> 9.80665 </value>
          </quotient>
        </atan>
      </function>
    </fcs_function>
    <fcs_function name="ap/att/roll-cmd-rad">
      <function>
        <atan>
          <quotient>
            <product>
              <property>ap/state/acc-scale</property>
              <cos><property>ap/att/pitch-cmd-rad</property></cos>
              <difference>
                <product><property>ap/acc/e-raw</property><cos><property>attitude/psi-rad</property></cos></product>
                <product><property>ap/acc/n-raw</property><sin><property>attitude/psi-rad</property></sin></product>
              </difference>
            </product>
            <value> 9.80665 </value>
          </quotient>
        </atan>
      </function>
    </fcs_function>

    <!-- attitude input shaping (ATC_INPUT_TC, ATC_ACCEL_R/P_MAX): the attitude target follows the lean command as a critically damped second-order system with time constant ATC_INPUT_TC, its acceleration and jerk limited; its rate and acceleration feed the rate loop forward -->
    <fcs_function name="ap/cm/roll-upd">
      <function><sum><property>ap/cm/roll</property><product><property>ap/cm/roll-rate</property><property>simulation/channel-dt</property></product></sum></function>
      <output>ap/cm/roll</output>
    </fcs_function>
    <fcs_function name="ap/cm/roll-err">
      <function><difference><property>ap/att/roll-cmd-rad</property><property>ap/cm/roll</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/cm/roll-vc">
      <function><product><sign><property>ap/cm/roll-err</property></sign><min><quotient><abs><property>ap/cm/roll-err</property></abs><max><value> 1e-09 </value><property>simulation/channel-dt</property></max></quotient><ifthen><gt><abs><property>ap/cm/roll-err</property></abs><product><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></gt><sqrt><product><value> 2.0 </value><property>ap/param/atc_accel_r_max</property><difference><abs><property>ap/cm/roll-err</property></abs><product><value> 0.5 </value><product><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></product></difference></product></sqrt><product><quotient><value> 1.0 </value><property>ap/param/atc_input_tc</property></quotient><abs><property>ap/cm/roll-err</property></abs></product></ifthen></min></product></function>
    </fcs_function>
    <fcs_function name="ap/cm/roll-vc2">
      <function><sum><property>ap/cm/roll-vc</property><ifthen><gt><product><property>ap/cm/roll-vc</property><property>ap/cm/roll-rate</property></product><value> 0.0 </value></gt><ifthen><le><abs><property>ap/cm/roll-err</property></abs><product><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></le><product><value> -1.0 </value><property>ap/cm/roll-rate</property></product><product><value> -1.0 </value><quotient><product><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property></product><max><value> 1e-09 </value><abs><property>ap/cm/roll-vc</property></abs></max></quotient><property>ap/cm/roll-rate</property></product></ifthen><value> 0.0 </value></ifthen></sum></function>
    </fcs_function>
    <fcs_function name="ap/cm/roll-acc-upd">
      <function><sum><property>ap/cm/roll-acc</property><max><product><value> -1.0 </value><product><quotient><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property></quotient><property>simulation/channel-dt</property></product></product><min><product><quotient><property>ap/param/atc_accel_r_max</property><property>ap/param/atc_input_tc</property></quotient><property>simulation/channel-dt</property></product><difference><max><product><value> -1.0 </value><property>ap/param/atc_accel_r_max</property></product><min><property>ap/param/atc_accel_r_max</property><product><difference><property>ap/cm/roll-vc2</property><property>ap/cm/roll-rate</property></difference><quotient><value> 1.0 </value><property>ap/param/atc_input_tc</property></quotient></product></min></max><property>ap/cm/roll-acc</property></difference></min></max></sum></function>
      <output>ap/cm/roll-acc</output>
    </fcs_function>
    <fcs_function name="ap/cm/roll-rate-upd">
      <function><sum><property>ap/cm/roll-rate</property><product><property>ap/cm/roll-acc</property><property>simulation/channel-dt</property></product></sum></function>
      <output>ap/cm/roll-rate</output>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-upd">
      <function><sum><property>ap/cm/pitch</property><product><property>ap/cm/pitch-rate</property><property>simulation/channel-dt</property></product></sum></function>
      <output>ap/cm/pitch</output>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-err">
      <function><difference><property>ap/att/pitch-cmd-rad</property><property>ap/cm/pitch</property></difference></function>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-vc">
      <function><product><sign><property>ap/cm/pitch-err</property></sign><min><quotient><abs><property>ap/cm/pitch-err</property></abs><max><value> 1e-09 </value><property>simulation/channel-dt</property></max></quotient><ifthen><gt><abs><property>ap/cm/pitch-err</property></abs><product><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></gt><sqrt><product><value> 2.0 </value><property>ap/param/atc_accel_p_max</property><difference><abs><property>ap/cm/pitch-err</property></abs><product><value> 0.5 </value><product><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></product></difference></product></sqrt><product><quotient><value> 1.0 </value><property>ap/param/atc_input_tc</property></quotient><abs><property>ap/cm/pitch-err</property></abs></product></ifthen></min></product></function>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-vc2">
      <function><sum><property>ap/cm/pitch-vc</property><ifthen><gt><product><property>ap/cm/pitch-vc</property><property>ap/cm/pitch-rate</property></product><value> 0.0 </value></gt><ifthen><le><abs><property>ap/cm/pitch-err</property></abs><product><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property><property>ap/param/atc_input_tc</property></product></le><product><value> -1.0 </value><property>ap/cm/pitch-rate</property></product><product><value> -1.0 </value><quotient><product><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property></product><max><value> 1e-09 </value><abs><property>ap/cm/pitch-vc</property></abs></max></quotient><property>ap/cm/pitch-rate</property></product></ifthen><value> 0.0 </value></ifthen></sum></function>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-acc-upd">
      <function><sum><property>ap/cm/pitch-acc</property><max><product><value> -1.0 </value><product><quotient><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property></quotient><property>simulation/channel-dt</property></product></product><min><product><quotient><property>ap/param/atc_accel_p_max</property><property>ap/param/atc_input_tc</property></quotient><property>simulation/channel-dt</property></product><difference><max><product><value> -1.0 </value><property>ap/param/atc_accel_p_max</property></product><min><property>ap/param/atc_accel_p_max</property><product><difference><property>ap/cm/pitch-vc2</property><property>ap/cm/pitch-rate</property></difference><quotient><value> 1.0 </value><property>ap/param/atc_input_tc</property></quotient></product></min></max><property>ap/cm/pitch-acc</property></difference></min></max></sum></function>
      <output>ap/cm/pitch-acc</output>
    </fcs_function>
    <fcs_function name="ap/cm/pitch-rate-upd">
      <function><sum><property>ap/cm/pitch-rate</property><product><property>ap/cm/pitch-acc</property><property>simulation/channel-dt</property></product></sum></function>
      <output>ap/cm/pitch-rate</output>
    </fcs_function>
    <!-- the attitude target the rate loop flies (and the crash check compares) -->
    <fcs_function name="ap/att/roll-tgt-rad">
      <function><ifthen><property>ap/param/bee_guid_shape</property><property>ap/cm/roll</property><property>ap/att/roll-cmd-rad</property></ifthen></function>
    </fcs_function>
    <fcs_function name="ap/att/pitch-tgt-rad">
      <function><ifthen><property>ap/param/bee_guid_shape</property><property>ap/cm/pitch</property><property>ap/att/pitch-cmd-rad</property></ifthen></function>
    </fcs_function>

    <!-- vertical: height -> climb rate (WPNAV_SPEED_UP/DN) -> acceleration -->
    <fcs_function name="ap/z/climb-cmd-mps">
      <function>
        <ifthen>
          <property>ap/zmode</property>
          <property>ap/cmd/climb-mps</property>
          <max>
            <product><value> -1.0 </value><property>ap/param/wpnav_speed_dn</property></product>
            <min>
              <property>ap/param/wpnav_speed_up</property>
              <product>
                <property>ap/param/psc_posz_p</property>
                <difference>
                  <property>ap/cmd/height-m</property>
                  <product><property>position/h-agl-ft</property><value> 0.3048 </value></product>
                </difference>
              </product>
            </min>
          </max>
        </ifthen>
      </function>
    </fcs_function>
    <fcs_function name="ap/z/acc-cmd-mps2">
      <function>
        <product>
          <property>ap/param/psc_velz_p</property>
          <sum>
            <property>ap/z/climb-cmd-mps</property>
            <product><property>velocities/v-down-fps</property><value> 0.3048 </value></product>
          </sum>
        </product>
      </function>
    </fcs_function>

    <!-- measured upward acceleration: specific force (total non-gravitational body force
         over mass, as an accelerometer measures it) rotated to the vertical, plus gravity -->
    <fcs_function name="ap/z/acc-meas-mps2">
      <function>
        <product>
          <value> -0.3048 </value>
          <sum>
            <property>accelerations/gravity-ft_sec2</property>
            <quotient>
              <sum>
                <product>
                  <value> -1.0 </value>
                  <sin><property>attitude/theta-rad</property></sin>
                  <property>forces/fbx-total-lbs</property>
                </product>
                <product>
                  <sin><property>attitude/phi-rad</property></sin>
                  <cos><property>attitude/theta-rad</property></cos>
                  <property>forces/fby-total-lbs</property>
                </product>
                <product>
                  <cos><property>attitude/phi-rad</property></cos>
                  <cos><property>attitude/theta-rad</property></cos>
                  <property>forces/fbz-total-lbs</property>
                </product>
              </sum>
              <property>inertia/mass-slugs</property>
            </quotient>
          </sum>
        </product>
      </function>
    </fcs_function>
    <fcs_function name="ap/z/acc-err-mps2">
      <function>
        <difference>
          <property>ap/z/acc-cmd-mps2</property>
          <property>ap/z/acc-meas-mps2</property>
        </difference>
      </function>
    </fcs_function>
    <fcs_function name="ap/z/i-update">
      <function>
        <ifthen>
          <property>ap/landed</property>
          <value> 0.0 </value>
          <max>
            <product><value> -1.0 </value><property>ap/param/psc_accz_imax</property></product>
            <min>
              <property>ap/param/psc_accz_imax</property>
              <sum>
                <property>ap/state/i-accz</property>
                <product>
                  <property>ap/param/psc_accz_i</property>
                  <property>ap/z/acc-err-mps2</property>
                  <property>simulation/channel-dt</property>
                </product>
              </sum>
            </min>
          </max>
        </ifthen>
      </function>
      <output>ap/state/i-accz</output>
    </fcs_function>
    <fcs_function name="ap/z/throttle">
      <function>
        <sum>
          <property>ap/param/mot_thst_hover</property>
          <product><property>ap/param/psc_accz_p</property><property>ap/z/acc-err-mps2</property></product>
          <property>ap/state/i-accz</property>
        </sum>
      </function>
    </fcs_function>

  </channel>

  <channel name="attitude and rate controller">

    <!-- throttle with angle boost (1/cos tilt, limited to 2x), 0 on the ground -->
    <fcs_function name="ap/thr/collective">
      <function>
        <ifthen>
          <property>ap/landed</property>
          <value> 0.0 </value>
          <max>
            <value> 0.0 </value>
            <min>
              <value> 1.0 </value>
              <quotient>
                <property>ap/z/throttle</property>
                <max>
                  <value> 0.5 </value>
                  <product>
                    <cos><property>attitude/phi-rad</property></cos>
                    <cos><property>attitude/theta-rad</property></cos>
                  </product>
                </max>
              </quotient>
            </min>
          </max>
        </ifthen>
      </function>
    </fcs_function>

    <!-- yaw error (wrapped) -> yaw-rate target (ATC_ANG_YAW_P), limited to ATC_SLEW_YAW -->
    <fcs_function name="ap/att/yaw-rate-cmd">
      <function>
        <max>
          <product><value> -1.0 </value><property>ap/param/atc_slew_yaw</property></product>
          <min>
            <property>ap/param/atc_slew_yaw</property>
            <product>
              <property>ap/param/atc_ang_yaw_p</property>
              <atan2>
                <sin><difference><property>ap/cmd/yaw-rad</property><property>attitude/psi-rad</property></difference></sin>
                <cos><difference><property>ap/cmd/yaw-rad</property><property>attitude/psi-rad</property></difference></cos>
              </atan2>
            </product>
          </min>
        </max>
      </function>
    </fcs_function>

    <!-- roll/pitch errors -> euler-rate targets (ATC_ANG_RLL_P, ATC_ANG_PIT_P), turned into
         body-rate targets with the euler kinematics, minus the measured body rates:
           p = phi' - sin(theta) psi'
           q = cos(phi) theta' + sin(phi) cos(theta) psi'
           r = cos(phi) cos(theta) psi' - sin(phi) theta'
         (the euler-rate targets are written inline to save FCS components) -->
    <fcs_function name="ap/rate/err-p">
      <function>
        <sum><product><property>ap/param/bee_guid_shape</property><property>ap/cm/roll-rate</property></product>
        <difference>
          <difference>
            <product>
              <property>ap/param/atc_ang_rll_p</property>
              <difference><property>ap/att/roll-tgt-rad</property><property>attitude/phi-rad</property></difference>
            </product>
            <product><sin><property>attitude/theta-rad</property></sin><property>ap/att/yaw-rate-cmd</property></product>
          </difference>
          <property>velocities/p-rad_sec</property>
        </difference>
      </sum></function>
    </fcs_function>
    <fcs_function name="ap/rate/err-q">
      <function>
        <sum><product><property>ap/param/bee_guid_shape</property><cos><property>attitude/phi-rad</property></cos><property>ap/cm/pitch-rate</property></product>
        <difference>
          <sum>
            <product>
              <cos><property>attitude/phi-rad</property></cos>
              <property>ap/param/atc_ang_pit_p</property>
              <difference><property>ap/att/pitch-tgt-rad</property><property>attitude/theta-rad</property></difference>
            </product>
            <product>
              <sin><property>attitude/phi-rad</property></sin>
              <cos><property>attitude/theta-rad</property></cos>
              <property>ap/att/yaw-rate-cmd</property>
            </product>
          </sum>
          <property>velocities/q-rad_sec</property>
        </difference>
      </sum></function>
    </fcs_function>
    <fcs_function name="ap/rate/err-r">
      <function>
        <sum><product><value> -1.0 </value><property>ap/param/bee_guid_shape</property><sin><property>attitude/phi-rad</property></sin><property>ap/cm/pitch-rate</property></product>
        <difference>
          <difference>
            <product>
              <cos><property>attitude/phi-rad</property></cos>
              <cos><property>attitude/theta-rad</property></cos>
              <property>ap/att/yaw-rate-cmd</property>
            </product>
            <product>
              <sin><property>attitude/phi-rad</property></sin>
              <property>ap/param/atc_ang_pit_p</property>
              <difference><property>ap/att/pitch-tgt-rad</property><property>attitude/theta-rad</property></difference>
            </product>
          </difference>
          <property>velocities/r-rad_sec</property>
        </difference>
      </sum></function>
    </fcs_function>

    <!-- Rate PIDs (ATC_RAT_*). The D term acts on the measured angular acceleration
         (D = -Kd * pdot) rather than on the error: the attitude targets change in 10 ms steps
         (the position controller runs every 3rd step) and an error derivative would kick at each
         step; ArduCopter avoids the same kick with its D-term filter and input shaping. -->
    <!-- rate-PID integrator triggers (JSBSim pid: < 0 resets, > 0 freezes): reset while
         disarmed, on the ground or external; frozen while the mixer cannot deliver the axis (ArduCopter's
         motor limit flags), read from the mixer's previous step -->
    <fcs_function name="ap/rate/rp-trigger">
      <function>
        <ifthen>
          <or>
            <property>ap/landed</property>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <property>ap/ext/enable</property>
          </or>
          <value> -1.0 </value>
          <gt>
            <product><value> 2.0 </value><property>ap/mix/rp-max</property></product>
            <difference><value> 1.0 </value><property>ap/param/mot_spin_min</property></difference>
          </gt>
        </ifthen>
      </function>
    </fcs_function>
    <fcs_function name="ap/rate/yaw-trigger">
      <function>
        <ifthen>
          <or>
            <property>ap/landed</property>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <property>ap/ext/enable</property>
          </or>
          <value> -1.0 </value>
          <lt>
            <sum><abs><property>ap/mix/yaw-lim</property></abs><value> 1e-9 </value></sum>
            <abs><product><value> 0.5 </value><property>ap/rate/yaw-out</property></product></abs>
          </lt>
        </ifthen>
      </function>
    </fcs_function>

    <!-- the D term acts on the angular acceleration relative to the shaped target's -->
    <fcs_function name="ap/rate/pdot-rel">
      <function><difference><property>accelerations/pdot-rad_sec2</property><product><property>ap/param/bee_guid_shape</property><property>ap/cm/roll-acc</property></product></difference></function>
    </fcs_function>
    <fcs_function name="ap/rate/qdot-rel">
      <function><difference><property>accelerations/qdot-rad_sec2</property><product><property>ap/param/bee_guid_shape</property><cos><property>attitude/phi-rad</property></cos><property>ap/cm/pitch-acc</property></product></difference></function>
    </fcs_function>
    <pid name="ap/rate/roll-pid">
      <input>ap/rate/err-p</input>
      <kp>ap/param/atc_rat_rll_p</kp>
      <ki type="rect">ap/param/atc_rat_rll_i</ki>
      <kd>-ap/param/atc_rat_rll_d</kd>
      <pvdot>ap/rate/pdot-rel</pvdot>
      <trigger>ap/rate/rp-trigger</trigger>
      <clipto><min>-1.0</min><max>1.0</max></clipto>
      <output>ap/rate/roll-out</output>
    </pid>
    <pid name="ap/rate/pitch-pid">
      <input>ap/rate/err-q</input>
      <kp>ap/param/atc_rat_pit_p</kp>
      <ki type="rect">ap/param/atc_rat_pit_i</ki>
      <kd>-ap/param/atc_rat_pit_d</kd>
      <pvdot>ap/rate/qdot-rel</pvdot>
      <trigger>ap/rate/rp-trigger</trigger>
      <clipto><min>-1.0</min><max>1.0</max></clipto>
      <output>ap/rate/pitch-out</output>
    </pid>
    <pid name="ap/rate/yaw-pid">
      <input>ap/rate/err-r</input>
      <kp>ap/param/atc_rat_yaw_p</kp>
      <ki type="rect">ap/param/atc_rat_yaw_i</ki>
      <kd>-ap/param/atc_rat_yaw_d</kd>
      <pvdot>accelerations/rdot-rad_sec2</pvdot>
      <trigger>ap/rate/yaw-trigger</trigger>
      <clipto><min>-1.0</min><max>1.0</max></clipto>
      <output>ap/rate/yaw-out</output>
    </pid>

    <!-- X-quad mixer (ArduCopter factors, normalised to +-0.5). Roll/pitch of motor 1 is
         rp-a, motor 2 -rp-a, motor 3 rp-b, motor 4 -rp-b. -->
    <fcs_function name="ap/mix/rp-a">
      <function>
        <product>
          <value> 0.5 </value>
          <difference><property>ap/rate/pitch-out</property><property>ap/rate/roll-out</property></difference>
        </product>
      </function>
    </fcs_function>
    <fcs_function name="ap/mix/rp-b">
      <function>
        <product>
          <value> 0.5 </value>
          <sum><property>ap/rate/pitch-out</property><property>ap/rate/roll-out</property></sum>
        </product>
      </function>
    </fcs_function>
    <!-- max(|rp-a|, |rp-b|) = 0.5 (|pitch| + |roll|) -->
    <fcs_function name="ap/mix/rp-max">
      <function>
        <product>
          <value> 0.5 </value>
          <sum><abs><property>ap/rate/pitch-out</property></abs><abs><property>ap/rate/roll-out</property></abs></sum>
        </product>
      </function>
    </fcs_function>
    <!-- roll and pitch have priority over collective: the collective is moved into the
         band where every motor can still add and remove the roll/pitch demand -->
    <fcs_function name="ap/mix/thr">
      <function>
        <max>
          <sum><property>ap/param/mot_spin_min</property><property>ap/mix/rp-max</property></sum>
          <min>
            <property>ap/thr/collective</property>
            <difference><value> 1.0 </value><property>ap/mix/rp-max</property></difference>
          </min>
        </max>
      </function>
    </fcs_function>
    <!-- yaw gets what headroom is left: |yaw mix| <= h = max(0, min(A, B)) with
         A = 1 - thr - rp_max (room above), B = thr - rp_max - MOT_SPIN_MIN (room below) -->
    <fcs_function name="ap/mix/yaw-lim">
      <function>
        <max>
          <min>
            <value> 0.0 </value>
            <max>
              <sum><property>ap/mix/thr</property><property>ap/mix/rp-max</property><value> -1.0 </value></sum>
              <sum>
                <difference><property>ap/mix/rp-max</property><property>ap/mix/thr</property></difference>
                <property>ap/param/mot_spin_min</property>
              </sum>
            </max>
          </min>
          <min>
            <max>
              <value> 0.0 </value>
              <min>
                <difference><difference><value> 1.0 </value><property>ap/mix/thr</property></difference><property>ap/mix/rp-max</property></difference>
                <difference><difference><property>ap/mix/thr</property><property>ap/mix/rp-max</property></difference><property>ap/param/mot_spin_min</property></difference>
              </min>
            </max>
            <product><value> 0.5 </value><property>ap/rate/yaw-out</property></product>
          </min>
        </max>
      </function>
    </fcs_function>

    <!-- motor outputs: with ap/ext/enable, the external ESC command ap/ext/m<i> clipped to
         [0, 1] (ArduPilot's SITL driving the airframe; armed and landed do not apply);
         otherwise 0 disarmed, MOT_SPIN_ARM armed on the ground, else the mix clipped to
         [MOT_SPIN_MIN, 1] -->
    <fcs_function name="ap/mix/m1">
      <function>
        <ifthen>
          <property>ap/ext/enable</property>
          <max><value> 0.0 </value><min><value> 1.0 </value><property>ap/ext/m1</property></min></max>
          <ifthen>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <value> 0.0 </value>
            <ifthen>
              <property>ap/landed</property>
              <property>ap/param/mot_spin_arm</property>
              <max>
                <property>ap/param/mot_spin_min</property>
                <min><value> 1.0 </value><sum><property>ap/mix/thr</property><property>ap/mix/rp-a</property><property>ap/mix/yaw-lim</property></sum></min>
              </max>
            </ifthen>
          </ifthen>
        </ifthen>
      </function>
      <output>rotor/m1/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m2">
      <function>
        <ifthen>
          <property>ap/ext/enable</property>
          <max><value> 0.0 </value><min><value> 1.0 </value><property>ap/ext/m2</property></min></max>
          <ifthen>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <value> 0.0 </value>
            <ifthen>
              <property>ap/landed</property>
              <property>ap/param/mot_spin_arm</property>
              <max>
                <property>ap/param/mot_spin_min</property>
                <min><value> 1.0 </value><sum><difference><property>ap/mix/thr</property><property>ap/mix/rp-a</property></difference><property>ap/mix/yaw-lim</property></sum></min>
              </max>
            </ifthen>
          </ifthen>
        </ifthen>
      </function>
      <output>rotor/m2/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m3">
      <function>
        <ifthen>
          <property>ap/ext/enable</property>
          <max><value> 0.0 </value><min><value> 1.0 </value><property>ap/ext/m3</property></min></max>
          <ifthen>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <value> 0.0 </value>
            <ifthen>
              <property>ap/landed</property>
              <property>ap/param/mot_spin_arm</property>
              <max>
                <property>ap/param/mot_spin_min</property>
                <min><value> 1.0 </value><difference><sum><property>ap/mix/thr</property><property>ap/mix/rp-b</property></sum><property>ap/mix/yaw-lim</property></difference></min>
              </max>
            </ifthen>
          </ifthen>
        </ifthen>
      </function>
      <output>rotor/m3/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m4">
      <function>
        <ifthen>
          <property>ap/ext/enable</property>
          <max><value> 0.0 </value><min><value> 1.0 </value><property>ap/ext/m4</property></min></max>
          <ifthen>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
            <value> 0.0 </value>
            <ifthen>
              <property>ap/landed</property>
              <property>ap/param/mot_spin_arm</property>
              <max>
                <property>ap/param/mot_spin_min</property>
                <min><value> 1.0 </value><difference><difference><property>ap/mix/thr</property><property>ap/mix/rp-b</property></difference><property>ap/mix/yaw-lim</property></difference></min>
              </max>
            </ifthen>
          </ifthen>
        </ifthen>
      </function>
      <output>rotor/m4/cmd</output>
    </fcs_function>

  </channel>

</system>
