<?xml version="1.0"?>
<!--
  quad450 ESCs, motors and rotors (physics, runs every step).

  Input:  rotor/m<i>/cmd                motor command in [0, 1] (from the autopilot mixer)
  State:  rotor/m<i>/omega-rad_sec      rotor speed, rad/s (plain property: settable at reset)
  Used by quad450.xml: thrust T = kT w^2 along body -z at each motor, torque Q = kQ w^2.

  The ESC + motor is a thrust-linearised drive (what ArduCopter's MOT_THST_EXPO aims at):
  a steady command c gives w = w_max sqrt(c), i.e. thrust c * T_max. The rotor speed follows
  that set-point with a first-order lag of time constant tau, discretised exactly for a
  set-point held over the step: w <- w + (1 - exp(-dt/tau)) (w_set - w). dt is
  simulation/dt, which JSBSim sets to 0 while it initialises (run_ic), so initialisation
  does not move the rotors.
-->
<system name="quad450-rotors">

  <!-- UIUC static coefficients of a 9x5 slow-flyer propeller (CT = 0.109919,
       CP = 0.040164, D = 0.2286 m), rho = 1.225 kg/m^3:
       kT = CT rho D^4 / (2 pi)^2, kQ = CP rho D^5 / (2 pi)^3. -->
  <property value="9.314381565e-06"> rotor/param/kt-N_per_rad2ps2 </property>
  <property value="1.238267779e-07"> rotor/param/kq-Nm_per_rad2ps2 </property>
  <property value="0.2286"> rotor/param/diameter-m </property>
  <!-- 8000 rpm at full command (MT2212 920 KV on 3S, loaded): T_max = 6.54 N per rotor -->
  <property value="837.758041"> rotor/param/omega-max-rad_sec </property>
  <property value="0.030"> rotor/param/tau-s </property>

  <!-- rotor/m<i>/cmd are written by the autopilot mixer (loaded before this file) -->
  <property value="0.0"> rotor/m1/omega-rad_sec </property>
  <property value="0.0"> rotor/m2/omega-rad_sec </property>
  <property value="0.0"> rotor/m3/omega-rad_sec </property>
  <property value="0.0"> rotor/m4/omega-rad_sec </property>

  <channel name="motor lag">

    <!-- lag gain of the exact (zero-order-hold) discretisation, 1 - exp(-dt/tau) -->
    <fcs_function name="rotor/lag-alpha">
      <function>
        <difference>
          <value> 1.0 </value>
          <exp>
            <quotient>
              <product><value> -1.0 </value><property>simulation/dt</property></product>
              <property>rotor/param/tau-s</property>
            </quotient>
          </exp>
        </difference>
      </function>
    </fcs_function>

    <fcs_function name="rotor/m1/omega-update">
      <function>
        <sum>
          <property>rotor/m1/omega-rad_sec</property>
          <product>
            <property>rotor/lag-alpha</property>
            <difference>
              <product>
                <property>rotor/param/omega-max-rad_sec</property>
                <sqrt><max><value> 0.0 </value><min><value> 1.0 </value><property>rotor/m1/cmd</property></min></max></sqrt>
              </product>
              <property>rotor/m1/omega-rad_sec</property>
            </difference>
          </product>
        </sum>
      </function>
      <output>rotor/m1/omega-rad_sec</output>
    </fcs_function>

    <fcs_function name="rotor/m2/omega-update">
      <function>
        <sum>
          <property>rotor/m2/omega-rad_sec</property>
          <product>
            <property>rotor/lag-alpha</property>
            <difference>
              <product>
                <property>rotor/param/omega-max-rad_sec</property>
                <sqrt><max><value> 0.0 </value><min><value> 1.0 </value><property>rotor/m2/cmd</property></min></max></sqrt>
              </product>
              <property>rotor/m2/omega-rad_sec</property>
            </difference>
          </product>
        </sum>
      </function>
      <output>rotor/m2/omega-rad_sec</output>
    </fcs_function>

    <fcs_function name="rotor/m3/omega-update">
      <function>
        <sum>
          <property>rotor/m3/omega-rad_sec</property>
          <product>
            <property>rotor/lag-alpha</property>
            <difference>
              <product>
                <property>rotor/param/omega-max-rad_sec</property>
                <sqrt><max><value> 0.0 </value><min><value> 1.0 </value><property>rotor/m3/cmd</property></min></max></sqrt>
              </product>
              <property>rotor/m3/omega-rad_sec</property>
            </difference>
          </product>
        </sum>
      </function>
      <output>rotor/m3/omega-rad_sec</output>
    </fcs_function>

    <fcs_function name="rotor/m4/omega-update">
      <function>
        <sum>
          <property>rotor/m4/omega-rad_sec</property>
          <product>
            <property>rotor/lag-alpha</property>
            <difference>
              <product>
                <property>rotor/param/omega-max-rad_sec</property>
                <sqrt><max><value> 0.0 </value><min><value> 1.0 </value><property>rotor/m4/cmd</property></min></max></sqrt>
              </product>
              <property>rotor/m4/omega-rad_sec</property>
            </difference>
          </product>
        </sum>
      </function>
      <output>rotor/m4/omega-rad_sec</output>
    </fcs_function>

  </channel>

</system>
