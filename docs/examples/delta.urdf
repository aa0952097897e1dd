<robot name="delta">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="platform"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="arm1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod1a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_psx"/>
  <link name="m_psy"/>
  <link name="m_psz_out"/>
  <link name="rod1b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="end1b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="pin1b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="arm2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod2a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="end2a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="pin2a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod2b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="end2b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="pin2b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="arm3"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod3a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="end3a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="pin3a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod3b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="end3b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="pin3b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="mot1" type="revolute">
    <origin xyz="0.2 0.0 0.0" rpy="0.0 0.5759586531581288 0.0"/>
    <parent link="base"/>
    <child link="arm1"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="u1a" type="revolute">
    <origin xyz="0.3 0.05 0.0" rpy="0.0 0.03814498748033912 3.141592653589793"/>
    <parent link="arm1"/>
    <child link="rod1a"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="ps_x" type="revolute">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod1a"/>
    <child link="m_psx"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="ps_y" type="revolute">
    <parent link="m_psx"/>
    <child link="m_psy"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="ps_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_psy"/>
    <child link="m_psz_out"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="plat" type="fixed">
    <origin xyz="0.04294153518427157 0.05000000000000001 -0.02561297632095827" rpy="5.437952899784816e-18 -0.5378136656777895 -3.141592653589793"/>
    <parent link="m_psz_out"/>
    <child link="platform"/>
    <axis xyz="0 0 0"/>
  </joint>
  <joint name="u1b" type="revolute">
    <origin xyz="0.3 -0.05 0.0" rpy="0.0 0.03814498748033912 3.141592653589793"/>
    <parent link="arm1"/>
    <child link="rod1b"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop1_A" type="fixed">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod1b"/>
    <child link="end1b"/>
  </joint>
  <joint name="closedloop1_B" type="fixed">
    <origin xyz="0.05 -0.05 0.0"/>
    <parent link="platform"/>
    <child link="pin1b"/>
  </joint>
  <joint name="mot2" type="revolute">
    <origin xyz="-0.09999999999999996 0.17320508075688776 0.0" rpy="0.0 0.5759586531581288 2.0943951023931953"/>
    <parent link="base"/>
    <child link="arm2"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="u2a" type="revolute">
    <origin xyz="0.3 0.05 0.0" rpy="0.0 0.03814498748033912 3.141592653589793"/>
    <parent link="arm2"/>
    <child link="rod2a"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop2_A" type="fixed">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod2a"/>
    <child link="end2a"/>
  </joint>
  <joint name="closedloop2_B" type="fixed">
    <origin xyz="-0.06830127018922193 0.018301270189221945 0.0"/>
    <parent link="platform"/>
    <child link="pin2a"/>
  </joint>
  <joint name="u2b" type="revolute">
    <origin xyz="0.3 -0.05 0.0" rpy="0.0 0.03814498748033912 3.1415926535897922"/>
    <parent link="arm2"/>
    <child link="rod2b"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop3_A" type="fixed">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod2b"/>
    <child link="end2b"/>
  </joint>
  <joint name="closedloop3_B" type="fixed">
    <origin xyz="0.01830127018922195 0.06830127018922193 0.0"/>
    <parent link="platform"/>
    <child link="pin2b"/>
  </joint>
  <joint name="mot3" type="revolute">
    <origin xyz="-0.10000000000000009 -0.17320508075688767 0.0" rpy="0.0 0.5759586531581288 4.1887902047863905"/>
    <parent link="base"/>
    <child link="arm3"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="u3a" type="revolute">
    <origin xyz="0.3 0.05 0.0" rpy="0.0 0.03814498748033912 3.141592653589793"/>
    <parent link="arm3"/>
    <child link="rod3a"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop4_A" type="fixed">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod3a"/>
    <child link="end3a"/>
  </joint>
  <joint name="closedloop4_B" type="fixed">
    <origin xyz="0.018301270189221897 -0.06830127018922194 0.0"/>
    <parent link="platform"/>
    <child link="pin3a"/>
  </joint>
  <joint name="u3b" type="revolute">
    <origin xyz="0.3 -0.05 0.0" rpy="0.0 0.03814498748033912 3.141592653589793"/>
    <parent link="arm3"/>
    <child link="rod3b"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop5_A" type="fixed">
    <origin xyz="0.0 0.0 -0.8"/>
    <parent link="rod3b"/>
    <child link="end3b"/>
  </joint>
  <joint name="closedloop5_B" type="fixed">
    <origin xyz="-0.06830127018922194 -0.0183012701892219 0.0"/>
    <parent link="platform"/>
    <child link="pin3b"/>
  </joint>
</robot>
