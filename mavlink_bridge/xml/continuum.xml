<?xml version="1.0"?>
<!-- continuum-payload MAVLink dialect: the cable-driven continuum arm as a payload component.
     Our commands use the MAV_CMD_USER_1..5 ids of common.xml so autopilots forward them;
     this dialect names them. The full-state message uses id 31010, which no dialect bundled
     with pymavlink uses (tests/mavlink/test_dialect.py checks common.xml and
     ardupilotmega.xml). -->
<mavlink>
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ARM_CMD">
      <description>Commands of the continuum arm payload (ids = MAV_CMD_USER_1..5, plus ARM_CONTROL).</description>
      <entry value="31010" name="ARM_CMD_SET_CONFIGURATION">
        <description>Move the arm to a configuration (MAV_CMD_USER_1). Long action: IN_PROGRESS then final ACK.</description>
        <param index="1" label="Theta" units="deg" minValue="0">Bending angle theta, 0..ARM_THETA_MAX.</param>
        <param index="2" label="Delta" units="deg">Bending-plane angle delta.</param>
        <param index="3" label="Move time" units="s">Move duration, 0 &lt; t &lt;= CMD_MOVE_T_MAX.</param>
      </entry>
      <entry value="31011" name="ARM_CMD_SET_TIP_POSITION">
        <description>Move the tip to a position in the arm base frame (MAV_CMD_USER_2). Long action.</description>
        <param index="1" label="X" units="mm">Tip x, base frame.</param>
        <param index="2" label="Y" units="mm">Tip y, base frame.</param>
        <param index="3" label="Z" units="mm">Tip z, base frame (along the straight backbone).</param>
        <param index="4" label="Move time" units="s">Move duration, 0 &lt; t &lt;= CMD_MOVE_T_MAX.</param>
      </entry>
      <entry value="31012" name="ARM_CMD_PERCH">
        <description>Perching sequence (MAV_CMD_USER_3). Start is a long action.</description>
        <param index="1" label="Action" enum="ARM_PERCH_ACTION">0 abort, 1 start, 2 release.</param>
        <param index="2" label="Contact threshold" units="N">Contact force threshold (start only).</param>
        <param index="3" label="Approach theta" units="deg">Approach bending angle (start only).</param>
        <param index="4" label="Approach delta" units="deg">Approach bending-plane angle (start only).</param>
      </entry>
      <entry value="31013" name="ARM_CMD_TARE">
        <description>Zero the force estimate; the arm must be unloaded (MAV_CMD_USER_4).</description>
      </entry>
      <entry value="31014" name="ARM_CMD_MODE">
        <description>Arm drive mode (MAV_CMD_USER_5).</description>
        <param index="1" label="Mode" enum="ARM_DRIVE_MODE">0 limp (torque off), 1 hold, 2 stow.</param>
      </entry>
      <entry value="31015" name="ARM_CMD_CONTROL">
        <description>Take (1) or release (0) the arm's control lock for the sending system/component.</description>
        <param index="1" label="Take">1 take control, 0 release.</param>
      </entry>
    </enum>
    <enum name="ARM_PERCH_ACTION">
      <entry value="0" name="ARM_PERCH_ACTION_ABORT"/>
      <entry value="1" name="ARM_PERCH_ACTION_START"/>
      <entry value="2" name="ARM_PERCH_ACTION_RELEASE"/>
    </enum>
    <enum name="ARM_DRIVE_MODE">
      <entry value="0" name="ARM_DRIVE_MODE_LIMP"/>
      <entry value="1" name="ARM_DRIVE_MODE_HOLD"/>
      <entry value="2" name="ARM_DRIVE_MODE_STOW"/>
    </enum>
    <enum name="ARM_DENY_REASON">
      <description>COMMAND_ACK.result_param2 when a command is not ACCEPTED.</description>
      <entry value="0" name="ARM_DENY_REASON_NONE"/>
      <entry value="1" name="ARM_DENY_REASON_NOT_A_NUMBER"><description>A parameter is NaN or infinite.</description></entry>
      <entry value="2" name="ARM_DENY_REASON_THETA_RANGE"><description>Theta outside 0..ARM_THETA_MAX.</description></entry>
      <entry value="3" name="ARM_DENY_REASON_MOVE_TIME_RANGE"><description>Move time not in (0, CMD_MOVE_T_MAX].</description></entry>
      <entry value="4" name="ARM_DENY_REASON_WORKSPACE"><description>Tip position out of the workspace.</description></entry>
      <entry value="5" name="ARM_DENY_REASON_BAD_ENUM"><description>An action/mode parameter is not one of its values.</description></entry>
      <entry value="6" name="ARM_DENY_REASON_THRESHOLD_RANGE"><description>Contact threshold out of range.</description></entry>
      <entry value="7" name="ARM_DENY_REASON_NOT_AUTHORIZED"><description>Not signed, or the sender is not an allowed commander.</description></entry>
      <entry value="8" name="ARM_DENY_REASON_LOCKED"><description>Another commander holds the control lock.</description></entry>
      <entry value="9" name="ARM_DENY_REASON_BUSY"><description>Another action is running.</description></entry>
      <entry value="10" name="ARM_DENY_REASON_FAULT"><description>The arm is in a fault.</description></entry>
      <entry value="11" name="ARM_DENY_REASON_FAILSAFE"><description>The payload is in failsafe.</description></entry>
      <entry value="12" name="ARM_DENY_REASON_NOT_READY"><description>Not ready (e.g. torque off, no estimate yet).</description></entry>
      <entry value="13" name="ARM_DENY_REASON_UNKNOWN_MESSAGE"><description>Message id we do not send.</description></entry>
      <entry value="14" name="ARM_DENY_REASON_INTERVAL_RANGE"><description>Message interval out of range.</description></entry>
      <entry value="15" name="ARM_DENY_REASON_UNREACHABLE"><description>No configuration reaches the tip position.</description></entry>
      <entry value="16" name="ARM_DENY_REASON_WRONG_STATE"><description>Not possible in the current perch state.</description></entry>
      <entry value="17" name="ARM_DENY_REASON_LOADED"><description>Tare refused: the arm is loaded or in contact.</description></entry>
      <entry value="18" name="ARM_DENY_REASON_INTERNAL"><description>The payload failed to execute it (see STATUSTEXT).</description></entry>
    </enum>
    <enum name="COMP_METADATA_TYPE">
      <description>Types of component metadata (the upstream MAVLink enum, which the common.xml bundled with pymavlink lacks).</description>
      <entry value="0" name="COMP_METADATA_TYPE_GENERAL"><description>General information about the component, with the URIs of the other metadata files.</description></entry>
      <entry value="1" name="COMP_METADATA_TYPE_PARAMETER"><description>Parameter metadata.</description></entry>
      <entry value="2" name="COMP_METADATA_TYPE_COMMANDS"><description>Meta data that specifies which commands and command parameters the vehicle supports.</description></entry>
      <entry value="3" name="COMP_METADATA_TYPE_PERIPHERALS"><description>Meta data that specifies external non-MAVLink peripherals.</description></entry>
      <entry value="4" name="COMP_METADATA_TYPE_EVENTS"><description>Meta data for the events interface.</description></entry>
      <entry value="5" name="COMP_METADATA_TYPE_ACTUATORS"><description>Meta data for actuator configuration (motors, servos and vehicle geometry) and testing.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="80" name="COMMAND_CANCEL">
      <description>Cancel a long running command (the upstream MAVLink definition, id 80, which the common.xml bundled with pymavlink lacks). The target ends the command with COMMAND_ACK MAV_RESULT_CANCELLED; the cancel itself is not ACKed.</description>
      <field type="uint8_t" name="target_system">System executing long running command. Should not be broadcast (0).</field>
      <field type="uint8_t" name="target_component">Component executing long running command.</field>
      <field type="uint16_t" name="command" enum="MAV_CMD">Command ID (of command to cancel).</field>
    </message>
    <message id="397" name="COMPONENT_METADATA">
      <description>Component metadata message, which may be requested using MAV_CMD_REQUEST_MESSAGE (the upstream MAVLink definition, id 397, which the common.xml bundled with pymavlink lacks). It holds the MAVLink FTP URI and CRC32 of the component's general metadata file, which names the other metadata files.</description>
      <field type="uint32_t" name="time_boot_ms" units="ms">Timestamp (time since system boot).</field>
      <field type="uint32_t" name="file_crc">CRC32 of the general metadata file.</field>
      <field type="char[100]" name="uri">MAVLink FTP URI for the general metadata file (COMP_METADATA_TYPE_GENERAL). The string needs to be zero terminated.</field>
    </message>
    <message id="31010" name="ARM_STATUS">
      <description>Full state of the continuum arm payload.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since payload boot).</field>
      <field type="float[3]" name="force" units="N">Estimated tip force, arm base frame (x, y, z).</field>
      <field type="float" name="theta" units="deg">Measured bending angle.</field>
      <field type="float" name="delta" units="deg">Measured bending-plane angle.</field>
      <field type="float" name="fmag" units="N">Force magnitude.</field>
      <field type="uint8_t" name="contact">1 when in contact.</field>
      <field type="uint8_t" name="perch_state">Perch state number.</field>
      <field type="uint8_t" name="health">MAV_STATE of the payload.</field>
    </message>
  </messages>
</mavlink>
