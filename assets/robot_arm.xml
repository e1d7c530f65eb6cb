<!-- One arm of the bimanual robot: a 5-joint arm (base yaw, shoulder, elbow and wrist pitch,
     wrist yaw) with a parallel two-finger gripper. The scene generator writes it twice, with
     {P} = l_ or r_ and {BASE} the mounting point on the table top. With all joints at zero the arm
     points forward (+y) and the gripper points down; the end-effector site {P}ee sits between
     the fingertips. Geoms are visual only (class robot): grasping is attach-on-grasp. -->
<body name="{P}base" pos="{BASE}">
  <geom class="robot" type="cylinder" size="0.055 0.03" pos="0 0 0.03" rgba="0.22 0.22 0.25 1"/>
  <body name="{P}turret" pos="0 0 0.06" gravcomp="1">
    <joint name="{P}j0" axis="0 0 1" range="-180 180" damping="4" armature="0.02"/>
    <geom class="robot" type="cylinder" size="0.04 0.03" pos="0 0 0.03" rgba="0.3 0.3 0.34 1"/>
    <body name="{P}upper" pos="0 0 0.06" gravcomp="1">
      <joint name="{P}j1" axis="1 0 0" range="-60 150" damping="4" armature="0.02"/>
      <geom class="robot" type="capsule" fromto="0 0 0 0 0.32 0" size="0.022" rgba="0.85 0.85 0.88 1"/>
      <body name="{P}fore" pos="0 0.32 0" gravcomp="1">
        <joint name="{P}j2" axis="1 0 0" range="-165 10" damping="3" armature="0.02"/>
        <geom class="robot" type="capsule" fromto="0 0 0 0 0.30 0" size="0.018" rgba="0.85 0.85 0.88 1"/>
        <body name="{P}wrist" pos="0 0.30 0" gravcomp="1">
          <joint name="{P}j3" axis="1 0 0" range="-120 120" damping="2" armature="0.01"/>
          <geom class="robot" type="sphere" size="0.022" rgba="0.3 0.3 0.34 1"/>
          <body name="{P}hand" pos="0 0 0" gravcomp="1">
            <joint name="{P}j4" axis="0 0 1" range="-180 180" damping="1" armature="0.01"/>
            <geom class="robot" type="box" size="0.012 0.012 0.03" pos="0 0 -0.03" rgba="0.3 0.3 0.34 1"/>
            <geom class="robot" type="box" size="0.048 0.014 0.008" pos="0 0 -0.066" rgba="0.95 0.55 0.1 1"/>
            <site name="{P}ee" pos="0 0 -0.1" size="0.006" rgba="1 0 0 0"/>
            <body name="{P}finger_a" pos="0.042 0 -0.074" gravcomp="1">
              <joint name="{P}fa" type="slide" axis="-1 0 0" range="0 0.03" damping="1"/>
              <geom class="robot" type="box" size="0.005 0.012 0.024" pos="0 0 -0.024" rgba="0.95 0.55 0.1 1"/>
            </body>
            <body name="{P}finger_b" pos="-0.042 0 -0.074" gravcomp="1">
              <joint name="{P}fb" type="slide" axis="1 0 0" range="0 0.03" damping="1"/>
              <geom class="robot" type="box" size="0.005 0.012 0.024" pos="0 0 -0.024" rgba="0.95 0.55 0.1 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>
<!-- actuators -->
<position name="{P}a0" joint="{P}j0" kp="300" kv="12"/>
<position name="{P}a1" joint="{P}j1" kp="400" kv="16"/>
<position name="{P}a2" joint="{P}j2" kp="300" kv="12"/>
<position name="{P}a3" joint="{P}j3" kp="150" kv="6"/>
<position name="{P}a4" joint="{P}j4" kp="80" kv="3"/>
<position name="{P}afa" joint="{P}fa" kp="200" kv="5"/>
<position name="{P}afb" joint="{P}fb" kp="200" kv="5"/>
