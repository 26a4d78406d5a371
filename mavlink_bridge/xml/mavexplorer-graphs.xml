<!-- continuum-payload: MAVExplorer graphs of the arm's telemetry in a tlog (MAVProxy's
     graph format, as in MAVProxy/tools/graphs/mavgraphs.xml). MAVExplorer loads every *.xml
     under ~/.mavproxy/: copy this file there (README "After the flight"), open a
     continuum-mavlink-*.tlog, then pick the graph from the Graphs menu or type
     `graph Continuum/...`.
     Our values are NAMED_VALUE_FLOAT / DEBUG_VECT messages told apart by their name, so each
     field is MESSAGE.field{MESSAGE.name=="NAME"} (a condition); ":2" puts a field on the second
     axis, <label> names it. -->
<graphs>
  <graph name="Continuum/ARM_FORCE tip force vector">
    <description>Estimated tip force (DEBUG_VECT ARM_FORCE), x, y, z in the arm base frame, N. The base z axis points down along the straight arm, x forward.</description>
    <expression>DEBUG_VECT.x{DEBUG_VECT.name=="ARM_FORCE"}&lt;Fx_N&gt; DEBUG_VECT.y{DEBUG_VECT.name=="ARM_FORCE"}&lt;Fy_N&gt; DEBUG_VECT.z{DEBUG_VECT.name=="ARM_FORCE"}&lt;Fz_N&gt;</expression>
  </graph>

  <graph name="Continuum/ARM_THETA and ARM_DELTA bending">
    <description>Measured bending angle theta (left axis) and bending-plane direction delta (right axis), degrees (NAMED_VALUE_FLOAT ARM_THETA, ARM_DELTA). Delta has no meaning while the arm is straight (theta near 0).</description>
    <expression>NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_THETA"}&lt;theta_deg&gt; NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_DELTA"}:2&lt;delta_deg&gt;</expression>
  </graph>

  <graph name="Continuum/ARM_FMAG force magnitude">
    <description>Estimated tip force magnitude |F|, N (NAMED_VALUE_FLOAT ARM_FMAG). In the demo, SIM_FTRU is the simulated plant's true force (absent in a real flight).</description>
    <expression>NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_FMAG"}&lt;Fmag_N&gt; NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="SIM_FTRU"}&lt;true_N&gt;</expression>
  </graph>

  <graph name="Continuum/ARM_CONT contact and perch state">
    <description>Contact flag ARM_CONT (0/1) and perch state ARM_STATE (0 IDLE, 1 DEPLOY, 2 APPROACH, 3 CONTACT, 4 PERCHED, 5 RELEASE, 6 STOW, 7 ABORT) on the left axis, force magnitude ARM_FMAG (N) on the right.</description>
    <expression>NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_CONT"}&lt;contact&gt; NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_STATE"}&lt;perch_state&gt; NAMED_VALUE_FLOAT.value{NAMED_VALUE_FLOAT.name=="ARM_FMAG"}:2&lt;Fmag_N&gt;</expression>
  </graph>
</graphs>
