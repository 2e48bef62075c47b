<?xml version="1.0"?>
<mavlink>
  <!-- heli-sitl private dialect.                                             -->
  <!-- Message ids 52100-52199 (free block after csAirLink 52000-52099).      -->
  <!-- Times are microseconds of SIMULATED time. Angles are radians.          -->
  <!-- A signal is c + sum_i a[i]*sin(w[i]*t + p[i]) for i < n_terms, with t  -->
  <!-- in seconds since activation; its terms are doubles so that a signal    -->
  <!-- typed by a human reaches the controller bit for bit.                   -->
  <include>common.xml</include>
  <enums>
    <enum name="HELI_AXIS">
      <description>Controlled axis of the helicopter.</description>
      <entry value="0" name="HELI_AXIS_X">
        <description>North position (NED x).</description>
      </entry>
      <entry value="1" name="HELI_AXIS_Y">
        <description>East position (NED y).</description>
      </entry>
      <entry value="2" name="HELI_AXIS_Z">
        <description>Down position (NED z).</description>
      </entry>
      <entry value="3" name="HELI_AXIS_PHI">
        <description>Roll angle.</description>
      </entry>
      <entry value="4" name="HELI_AXIS_THETA">
        <description>Pitch angle.</description>
      </entry>
      <entry value="5" name="HELI_AXIS_PSI">
        <description>Yaw angle.</description>
      </entry>
    </enum>
    <enum name="HELI_RESULT">
      <description>Outcome of a boundary or trajectory update.</description>
      <entry value="0" name="HELI_RESULT_ACCEPTED">
        <description>Accepted; takes effect at its activation time.</description>
      </entry>
      <entry value="1" name="HELI_RESULT_NOT_FINITE">
        <description>A term is NaN or infinite.</description>
      </entry>
      <entry value="2" name="HELI_RESULT_INVERTED">
        <description>The lower bound is not below the upper bound at some time.</description>
      </entry>
      <entry value="3" name="HELI_RESULT_NO_MARGIN">
        <description>The vehicle or its reference would start outside the new bounds.</description>
      </entry>
      <entry value="4" name="HELI_RESULT_IN_PAST">
        <description>The activation time has already passed.</description>
      </entry>
      <entry value="5" name="HELI_RESULT_BAD_AXIS">
        <description>The axis is not valid for this message.</description>
      </entry>
      <entry value="6" name="HELI_RESULT_TOO_MANY_TERMS">
        <description>n_terms is larger than 3.</description>
      </entry>
      <entry value="7" name="HELI_RESULT_DENIED">
        <description>Refused in the current mode or state.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="52100" name="HELI_BOUNDARY">
      <description>Time-varying safety boundary of one axis: lower and upper bounds, each a sum of sinusoids.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="seq">Update sequence number, echoed in the ack.</field>
      <field type="uint8_t" name="axis" enum="HELI_AXIS">Axis the boundary applies to.</field>
      <field type="uint64_t" name="activation_time_usec" units="us">Simulated time at which the boundary takes effect.</field>
      <field type="double" name="lower_c">Lower bound: constant term.</field>
      <field type="uint8_t" name="lower_n_terms">Lower bound: number of sinusoids used (0..3).</field>
      <field type="double[3]" name="lower_a">Lower bound: amplitudes.</field>
      <field type="double[3]" name="lower_w" units="rad/s">Lower bound: angular frequencies.</field>
      <field type="double[3]" name="lower_p" units="rad">Lower bound: phases.</field>
      <field type="double" name="upper_c">Upper bound: constant term.</field>
      <field type="uint8_t" name="upper_n_terms">Upper bound: number of sinusoids used (0..3).</field>
      <field type="double[3]" name="upper_a">Upper bound: amplitudes.</field>
      <field type="double[3]" name="upper_w" units="rad/s">Upper bound: angular frequencies.</field>
      <field type="double[3]" name="upper_p" units="rad">Upper bound: phases.</field>
    </message>
    <message id="52101" name="HELI_BOUNDARY_ACK">
      <description>Answer to HELI_BOUNDARY.</description>
      <field type="uint8_t" name="target_system">System ID of the sender of the update.</field>
      <field type="uint8_t" name="target_component">Component ID of the sender of the update.</field>
      <field type="uint16_t" name="seq">Sequence number of the update.</field>
      <field type="uint8_t" name="axis" enum="HELI_AXIS">Axis of the update.</field>
      <field type="uint8_t" name="result" enum="HELI_RESULT">Outcome.</field>
    </message>
    <message id="52102" name="HELI_BOUNDARY_REQUEST">
      <description>Ask for the boundaries in force; answered with HELI_BOUNDARY messages.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint8_t" name="axis">Axis (HELI_AXIS), or 255 for all axes.</field>
    </message>
    <message id="52103" name="HELI_TRAJECTORY">
      <description>Desired trajectory of one axis (X, Y, Z or PSI) as a sum of sinusoids.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="seq">Update sequence number, echoed in the ack.</field>
      <field type="uint8_t" name="axis" enum="HELI_AXIS">Axis (X, Y, Z or PSI).</field>
      <field type="uint64_t" name="activation_time_usec" units="us">Simulated time at which the trajectory takes effect.</field>
      <field type="double" name="c">Constant term.</field>
      <field type="uint8_t" name="n_terms">Number of sinusoids used (0..3).</field>
      <field type="double[3]" name="a">Amplitudes.</field>
      <field type="double[3]" name="w" units="rad/s">Angular frequencies.</field>
      <field type="double[3]" name="p" units="rad">Phases.</field>
    </message>
    <message id="52104" name="HELI_TRAJECTORY_ACK">
      <description>Answer to HELI_TRAJECTORY.</description>
      <field type="uint8_t" name="target_system">System ID of the sender of the update.</field>
      <field type="uint8_t" name="target_component">Component ID of the sender of the update.</field>
      <field type="uint16_t" name="seq">Sequence number of the update.</field>
      <field type="uint8_t" name="axis" enum="HELI_AXIS">Axis of the update.</field>
      <field type="uint8_t" name="result" enum="HELI_RESULT">Outcome.</field>
    </message>
    <message id="52110" name="HELI_CTRL_POS">
      <description>Position loop internals (x, y, z in NED), for logging.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the step.</field>
      <field type="float[3]" name="pos_d" units="m">Desired position.</field>
      <field type="float[3]" name="pos_c" units="m">Safety protection algorithm output.</field>
      <field type="float[3]" name="pos_r" units="m">Safe reference (second-order DSC output).</field>
      <field type="float[3]" name="bound_low" units="m">Lower boundary in force.</field>
      <field type="float[3]" name="bound_up" units="m">Upper boundary in force.</field>
      <field type="float[3]" name="z1">Tracking error z1.</field>
      <field type="float[3]" name="e1">Compensated error e1.</field>
      <field type="float[3]" name="z2">Tracking error z2.</field>
      <field type="float[3]" name="e2">Compensated error e2.</field>
      <field type="float[3]" name="rho1">Compensation signal rho1.</field>
      <field type="float[3]" name="d1_hat" units="m/s/s">Observer estimate of the disturbance d1.</field>
      <field type="float[3]" name="fls1" units="m/s/s">Fuzzy logic system output.</field>
      <field type="float[3]" name="alpha1">Virtual control alpha1.</field>
      <field type="float[3]" name="force" units="N">Commanded force Sigma1 (NED).</field>
      <field type="float" name="thrust" units="N">Extracted main rotor thrust.</field>
    </message>
    <message id="52111" name="HELI_CTRL_ATT">
      <description>Attitude loop internals (phi, theta, psi), for logging.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the step.</field>
      <field type="float[3]" name="att_d" units="rad">Desired attitude.</field>
      <field type="float[3]" name="att_c" units="rad">Safety protection algorithm output.</field>
      <field type="float[3]" name="att_r" units="rad">Safe reference (second-order DSC output).</field>
      <field type="float[3]" name="bound_low" units="rad">Lower boundary in force.</field>
      <field type="float[3]" name="bound_up" units="rad">Upper boundary in force.</field>
      <field type="float[3]" name="z3">Tracking error z3.</field>
      <field type="float[3]" name="e3">Compensated error e3.</field>
      <field type="float[3]" name="z4">Tracking error z4.</field>
      <field type="float[3]" name="e4">Compensated error e4.</field>
      <field type="float[3]" name="rho3">Compensation signal rho3.</field>
      <field type="float[3]" name="d2_hat">Observer estimate of the disturbance d2.</field>
      <field type="float[3]" name="fls2">Fuzzy logic system output.</field>
      <field type="float[3]" name="alpha2">Virtual control alpha2.</field>
      <field type="float[3]" name="mu_c" units="rad">Commanded attitude from thrust extraction.</field>
      <field type="float[3]" name="torque" units="N.m">Commanded torque.</field>
    </message>
    <message id="52112" name="HELI_SIM_TRUTH">
      <description>Ground truth known only to the simulator, for judging the observers.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the step.</field>
      <field type="float[3]" name="d1" units="m/s/s">External disturbance on the translational dynamics.</field>
      <field type="float[3]" name="d2">External disturbance on the rotational dynamics.</field>
      <field type="float[3]" name="dfv" units="m/s/s">Translational model uncertainty (true plant minus nominal model).</field>
      <field type="float[3]" name="dfmu">Rotational model uncertainty (true plant minus nominal model).</field>
    </message>
    <message id="52113" name="HELI_CTRL_USER">
      <description>The named internal signals a user's controller publishes (autopilot.api), one message per control step, for logging: value[i] is the signal named by the i-th of the comma-separated names.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time of the step.</field>
      <field type="float[16]" name="value">Signal values in the order of names; the unused ones 0.</field>
      <field type="uint8_t" name="count">Number of signals (0..16).</field>
      <field type="char[175]" name="names">The signals' names (1..10 ASCII characters each), separated by commas.</field>
    </message>
    <message id="52120" name="HELI_LINK_STATS">
      <description>Receive-side link counters of one process.</description>
      <field type="uint64_t" name="time_usec" units="us">Simulated time.</field>
      <field type="uint32_t" name="frames_ok">Frames decoded.</field>
      <field type="uint32_t" name="bad_crc">Frames dropped for a wrong checksum.</field>
      <field type="uint32_t" name="bad_length">Datagrams dropped because they were not whole frames (bad magic, truncated, or trailing bytes).</field>
      <field type="uint32_t" name="bad_signature">Frames dropped for a missing, wrong or replayed signature.</field>
      <field type="uint32_t" name="unknown_id">Frames dropped for a message id outside the dialect.</field>
      <field type="uint32_t" name="resends">Lockstep resends after a timeout.</field>
      <field type="uint32_t" name="late">Lockstep answers that arrived after a resend or out of step.</field>
    </message>
  </messages>
</mavlink>
