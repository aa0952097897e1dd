<robot name="fivebar">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="A1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="A2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="effector"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="sphere_a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="B1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="B2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="sphere_b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="mot1" type="revolute">
    <origin xyz="-0.2 0.0 0.0" rpy="0.0 0.0 2.0943951023931953"/>
    <parent link="base"/>
    <child link="A1"/>
    <axis xyz="0 0 1"/>
    <limit effort="3" velocity="2"/>
  </joint>
  <joint name="free1" type="revolute">
    <origin xyz="0.3 0.0 0.0" rpy="0.0 0.0 -1.6057029118347832"/>
    <parent link="A1"/>
    <child link="A2"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="eff" type="fixed">
    <origin xyz="0.4 0.0 0.0"/>
    <parent link="A2"/>
    <child link="effector"/>
    <axis xyz="0 0 0"/>
  </joint>
  <joint name="closedloop1_A" type="revolute">
    <parent link="effector"/>
    <child link="sphere_a"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot2" type="revolute">
    <origin xyz="0.2 0.0 0.0" rpy="0.0 0.0 1.0471975511965976"/>
    <parent link="base"/>
    <child link="B1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="free2" type="revolute">
    <origin xyz="0.3 0.0 0.0" rpy="0.0 0.0 1.6057029118347832"/>
    <parent link="B1"/>
    <child link="B2"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop1_B" type="revolute">
    <origin xyz="0.4 0.0 0.0" rpy="0.0 0.0 -2.1642082724729685"/>
    <parent link="B2"/>
    <child link="sphere_b"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
</robot>
