<!-- One human hand and forearm, moved by a mocap body (the person is not a robot: no joints to
     control, just a path). {P} = l_ or r_, {S} = "-" (left) or "" (right) and {N} the opposite: the forearm runs back
     and outward toward the person. The pinch point {P}pinch between thumb and index finger is the
     "end effector" the rubric scores. Geoms are visual only (class human). -->
<body name="{P}hand" mocap="true" pos="{BASE}">
  <site name="{P}pinch" pos="0 0 0" size="0.006" rgba="1 0 0 0"/>
  <geom class="human" type="ellipsoid" size="0.038 0.05 0.016" pos="{S}0.012 -0.045 0.035" euler="20 0 0"/>
  <geom class="human" type="capsule" fromto="{S}0.015 -0.08 0.05 {S}0.035 -0.13 0.075" size="0.022"/>
  <geom class="human" type="capsule" fromto="{S}0.035 -0.13 0.075 {S}0.11 -0.33 0.2" size="0.026" rgba="0.18 0.24 0.45 1"/>
  <geom class="human" type="capsule" fromto="{S}0.03 -0.015 0.03 {S}0.045 0.02 0.02" size="0.008"/>
  <geom class="human" type="capsule" fromto="{S}0.015 -0.01 0.034 {S}0.02 0.025 0.025" size="0.008"/>
  <body name="{P}thumb" pos="{N}0.03 -0.04 0.02">
    <joint name="{P}th" type="slide" axis="{S}1 0 0" range="0 0.02" damping="1"/>
    <geom class="human" type="capsule" fromto="0 0 0 {S}0.004 0.04 -0.02" size="0.009"/>
  </body>
  <body name="{P}index" pos="0 0.01 0.03">
    <joint name="{P}ix" type="slide" axis="0 0 -1" range="0 0.02" damping="1"/>
    <geom class="human" type="capsule" fromto="0 0 0 0 0.035 -0.03" size="0.008"/>
  </body>
</body>
<!-- actuators -->
<position name="{P}ath" joint="{P}th" kp="50" kv="1"/>
<position name="{P}aix" joint="{P}ix" kp="50" kv="1"/>
