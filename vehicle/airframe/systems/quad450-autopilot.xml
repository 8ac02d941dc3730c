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

  <!-- parameters (SI); names follow the ArduPilot parameter each comes from -->
  <property value="3.0"> ap/param/psc_velxy_p </property>     <!-- 1/s -->
  <property value="1.5"> ap/param/psc_velxy_i </property>     <!-- 1/s^2 -->
  <property value="2.0"> ap/param/psc_velxy_imax </property>  <!-- m/s^2 -->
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

  <!-- integrator states -->
  <property value="0.0"> ap/state/i-vn </property>
  <property value="0.0"> ap/state/i-ve </property>
  <property value="0.0"> ap/state/i-accz </property>
  <property value="1.0"> ap/state/acc-scale </property>

  <channel name="position controller" execrate="3">

    <!-- horizontal velocity errors, m/s -->
    <fcs_function name="ap/vel/err-n">
      <function>
        <difference>
          <property>ap/cmd/vn-mps</property>
          <product><property>velocities/v-north-fps</property><value> 0.3048 </value></product>
        </difference>
      </function>
    </fcs_function>
    <fcs_function name="ap/vel/err-e">
      <function>
        <difference>
          <property>ap/cmd/ve-mps</property>
          <product><property>velocities/v-east-fps</property><value> 0.3048 </value></product>
        </difference>
      </function>
    </fcs_function>

    <!-- PSC_VELXY_I integrators: clipped to +-IMAX, frozen while the acceleration demand is
         limited by ANGLE_MAX (ArduCopter's limit flags), zero on the ground. -->
    <fcs_function name="ap/vel/i-n-update">
      <function>
        <ifthen>
          <property>ap/landed</property>
          <value> 0.0 </value>
          <max>
            <product><value> -1.0 </value><property>ap/param/psc_velxy_imax</property></product>
            <min>
              <property>ap/param/psc_velxy_imax</property>
              <sum>
                <property>ap/state/i-vn</property>
                <ifthen>
                  <lt><property>ap/state/acc-scale</property><value> 0.999999 </value></lt>
                  <value> 0.0 </value>
                  <product>
                    <property>ap/param/psc_velxy_i</property>
                    <property>ap/vel/err-n</property>
                    <property>simulation/channel-dt</property>
                  </product>
                </ifthen>
              </sum>
            </min>
          </max>
        </ifthen>
      </function>
      <output>ap/state/i-vn</output>
    </fcs_function>
    <fcs_function name="ap/vel/i-e-update">
      <function>
        <ifthen>
          <property>ap/landed</property>
          <value> 0.0 </value>
          <max>
            <product><value> -1.0 </value><property>ap/param/psc_velxy_imax</property></product>
            <min>
              <property>ap/param/psc_velxy_imax</property>
              <sum>
                <property>ap/state/i-ve</property>
                <ifthen>
                  <lt><property>ap/state/acc-scale</property><value> 0.999999 </value></lt>
                  <value> 0.0 </value>
                  <product>
                    <property>ap/param/psc_velxy_i</property>
                    <property>ap/vel/err-e</property>
                    <property>simulation/channel-dt</property>
                  </product>
                </ifthen>
              </sum>
            </min>
          </max>
        </ifthen>
      </function>
      <output>ap/state/i-ve</output>
    </fcs_function>

    <!-- unlimited acceleration demand, m/s^2 NED -->
    <fcs_function name="ap/acc/n-raw">
      <function>
        <sum>
          <product><property>ap/param/psc_velxy_p</property><property>ap/vel/err-n</property></product>
          <property>ap/state/i-vn</property>
        </sum>
      </function>
    </fcs_function>
    <fcs_function name="ap/acc/e-raw">
      <function>
        <sum>
          <product><property>ap/param/psc_velxy_p</property><property>ap/vel/err-e</property></product>
          <property>ap/state/i-ve</property>
        </sum>
      </function>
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
        <difference>
          <difference>
            <product>
              <property>ap/param/atc_ang_rll_p</property>
              <difference><property>ap/att/roll-cmd-rad</property><property>attitude/phi-rad</property></difference>
            </product>
            <product><sin><property>attitude/theta-rad</property></sin><property>ap/att/yaw-rate-cmd</property></product>
          </difference>
          <property>velocities/p-rad_sec</property>
        </difference>
      </function>
    </fcs_function>
    <fcs_function name="ap/rate/err-q">
      <function>
        <difference>
          <sum>
            <product>
              <cos><property>attitude/phi-rad</property></cos>
              <property>ap/param/atc_ang_pit_p</property>
              <difference><property>ap/att/pitch-cmd-rad</property><property>attitude/theta-rad</property></difference>
            </product>
            <product>
              <sin><property>attitude/phi-rad</property></sin>
              <cos><property>attitude/theta-rad</property></cos>
              <property>ap/att/yaw-rate-cmd</property>
            </product>
          </sum>
          <property>velocities/q-rad_sec</property>
        </difference>
      </function>
    </fcs_function>
    <fcs_function name="ap/rate/err-r">
      <function>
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
              <difference><property>ap/att/pitch-cmd-rad</property><property>attitude/theta-rad</property></difference>
            </product>
          </difference>
          <property>velocities/r-rad_sec</property>
        </difference>
      </function>
    </fcs_function>

    <!-- Rate PIDs (ATC_RAT_*). The D term acts on the measured angular acceleration
         (D = -Kd * pdot) rather than on the error: the attitude targets change in 10 ms steps
         (the position controller runs every 3rd step) and an error derivative would kick at each
         step; ArduCopter avoids the same kick with its D-term filter and input shaping. -->
    <!-- rate-PID integrator triggers (JSBSim pid: < 0 resets, > 0 freezes): reset while
         disarmed or on the ground; frozen while the mixer cannot deliver the axis (ArduCopter's
         motor limit flags), read from the mixer's previous step -->
    <fcs_function name="ap/rate/rp-trigger">
      <function>
        <ifthen>
          <or>
            <property>ap/landed</property>
            <lt><property>ap/armed</property><value> 0.5 </value></lt>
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
          </or>
          <value> -1.0 </value>
          <lt>
            <sum><abs><property>ap/mix/yaw-lim</property></abs><value> 1e-9 </value></sum>
            <abs><product><value> 0.5 </value><property>ap/rate/yaw-out</property></product></abs>
          </lt>
        </ifthen>
      </function>
    </fcs_function>

    <pid name="ap/rate/roll-pid">
      <input>ap/rate/err-p</input>
      <kp>ap/param/atc_rat_rll_p</kp>
      <ki type="rect">ap/param/atc_rat_rll_i</ki>
      <kd>-ap/param/atc_rat_rll_d</kd>
      <pvdot>accelerations/pdot-rad_sec2</pvdot>
      <trigger>ap/rate/rp-trigger</trigger>
      <clipto><min>-1.0</min><max>1.0</max></clipto>
      <output>ap/rate/roll-out</output>
    </pid>
    <pid name="ap/rate/pitch-pid">
      <input>ap/rate/err-q</input>
      <kp>ap/param/atc_rat_pit_p</kp>
      <ki type="rect">ap/param/atc_rat_pit_i</ki>
      <kd>-ap/param/atc_rat_pit_d</kd>
      <pvdot>accelerations/qdot-rad_sec2</pvdot>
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

    <!-- motor outputs: 0 disarmed, MOT_SPIN_ARM armed on the ground, else the mix clipped
         to [MOT_SPIN_MIN, 1] -->
    <fcs_function name="ap/mix/m1">
      <function>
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
      </function>
      <output>rotor/m1/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m2">
      <function>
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
      </function>
      <output>rotor/m2/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m3">
      <function>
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
      </function>
      <output>rotor/m3/cmd</output>
    </fcs_function>
    <fcs_function name="ap/mix/m4">
      <function>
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
      </function>
      <output>rotor/m4/cmd</output>
    </fcs_function>

  </channel>

</system>
