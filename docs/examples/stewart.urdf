<robot name="stewart">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="platform"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sa1x"/>
  <link name="m_sa1y"/>
  <link name="cyl1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top1"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sb1x"/>
  <link name="m_sb1y"/>
  <link name="m_sa2x"/>
  <link name="m_sa2y"/>
  <link name="cyl2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top2"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sb2x"/>
  <link name="m_sb2y"/>
  <link name="cl2a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="cl2b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sa3x"/>
  <link name="m_sa3y"/>
  <link name="cyl3"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod3"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top3"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sb3x"/>
  <link name="m_sb3y"/>
  <link name="cl3a"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="cl3b"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sa4x"/>
  <link name="m_sa4y"/>
  <link name="cyl4"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod4"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top4"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop4_A_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop4_B_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sa5x"/>
  <link name="m_sa5y"/>
  <link name="cyl5"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod5"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top5"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop5_A_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop5_B_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="m_sa6x"/>
  <link name="m_sa6y"/>
  <link name="cyl6"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="rod6"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="top6"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop6_A_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="closedloop6_B_frame"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="sa1_x" type="revolute">
    <origin xyz="0.3912590402935223 -0.08316467632710374 0.0" rpy="0.0 0.45781761282822114 -2.711956992038722"/>
    <parent link="base"/>
    <child link="m_sa1x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa1_y" type="revolute">
    <parent link="m_sa1x"/>
    <child link="m_sa1y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa1_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa1y"/>
    <child link="cyl1"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot1" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl1"/>
    <child link="rod1"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb1_x" type="revolute">
    <parent link="rod1"/>
    <child link="m_sb1x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb1_y" type="revolute">
    <parent link="m_sb1x"/>
    <child link="m_sb1y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb1_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sb1y"/>
    <child link="top1"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="plat" type="fixed">
    <origin xyz="0.06700041611983078 -0.23858135411666806 0.03301335650349054" rpy="-0.20243184316586346 0.4135059542638216 2.669357713162634"/>
    <parent link="top1"/>
    <child link="platform"/>
    <axis xyz="0 0 0"/>
  </joint>
  <joint name="sa2_x" type="revolute">
    <origin xyz="0.3912590402935223 0.08316467632710374 0.0" rpy="0.0 0.45781761282822114 2.711956992038722"/>
    <parent link="base"/>
    <child link="m_sa2x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa2_y" type="revolute">
    <parent link="m_sa2x"/>
    <child link="m_sa2y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa2_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa2y"/>
    <child link="cyl2"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot2" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl2"/>
    <child link="rod2"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb2_x" type="revolute">
    <parent link="rod2"/>
    <child link="m_sb2x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb2_y" type="revolute">
    <parent link="m_sb2x"/>
    <child link="m_sb2y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb2_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sb2y"/>
    <child link="top2"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop2_A" type="fixed">
    <parent link="top2"/>
    <child link="cl2a"/>
  </joint>
  <joint name="closedloop2_B" type="fixed">
    <origin xyz="0.16728265158971456 0.18578620636934856 0.0"/>
    <parent link="platform"/>
    <child link="cl2b"/>
  </joint>
  <joint name="sa3_x" type="revolute">
    <origin xyz="-0.12360679774997894 0.3804226065180615 0.0" rpy="0.0 0.45781761282822114 -0.6175618896455265"/>
    <parent link="base"/>
    <child link="m_sa3x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa3_y" type="revolute">
    <parent link="m_sa3x"/>
    <child link="m_sa3y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa3_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa3y"/>
    <child link="cyl3"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot3" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl3"/>
    <child link="rod3"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb3_x" type="revolute">
    <parent link="rod3"/>
    <child link="m_sb3x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb3_y" type="revolute">
    <parent link="m_sb3x"/>
    <child link="m_sb3y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sb3_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sb3y"/>
    <child link="top3"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="closedloop3_A" type="fixed">
    <parent link="top3"/>
    <child link="cl3a"/>
  </joint>
  <joint name="closedloop3_B" type="fixed">
    <origin xyz="0.07725424859373686 0.23776412907378838 0.0"/>
    <parent link="platform"/>
    <child link="cl3b"/>
  </joint>
  <joint name="sa4_x" type="revolute">
    <origin xyz="-0.2676522425435433 0.2972579301909577 0.0" rpy="0.0 0.45781761282822114 -1.476833212747669"/>
    <parent link="base"/>
    <child link="m_sa4x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa4_y" type="revolute">
    <parent link="m_sa4x"/>
    <child link="m_sa4y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa4_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa4y"/>
    <child link="cyl4"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot4" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl4"/>
    <child link="rod4"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sph4" type="revolute">
    <parent link="rod4"/>
    <child link="top4"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="fa4" type="fixed">
    <parent link="top4"/>
    <child link="closedloop4_A_frame"/>
  </joint>
  <joint name="fb4" type="fixed">
    <origin xyz="-0.24453690018345142 0.05197792270443983 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="platform"/>
    <child link="closedloop4_B_frame"/>
  </joint>
  <joint name="sa5_x" type="revolute">
    <origin xyz="-0.26765224254354325 -0.29725793019095775 0.0" rpy="0.0 0.45781761282822114 1.4768332127476693"/>
    <parent link="base"/>
    <child link="m_sa5x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa5_y" type="revolute">
    <parent link="m_sa5x"/>
    <child link="m_sa5y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa5_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa5y"/>
    <child link="cyl5"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot5" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl5"/>
    <child link="rod5"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sph5" type="revolute">
    <parent link="rod5"/>
    <child link="top5"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="fa5" type="fixed">
    <parent link="top5"/>
    <child link="closedloop5_A_frame"/>
  </joint>
  <joint name="fb5" type="fixed">
    <origin xyz="-0.2445369001834514 -0.05197792270443988 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="platform"/>
    <child link="closedloop5_B_frame"/>
  </joint>
  <joint name="sa6_x" type="revolute">
    <origin xyz="-0.12360679774997903 -0.3804226065180614 0.0" rpy="0.0 0.45781761282822114 0.6175618896455263"/>
    <parent link="base"/>
    <child link="m_sa6x"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa6_y" type="revolute">
    <parent link="m_sa6x"/>
    <child link="m_sa6y"/>
    <axis xyz="0 1 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sa6_z" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="m_sa6y"/>
    <child link="cyl6"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="mot6" type="prismatic">
    <origin xyz="0.0 0.0 0.5534016515269851"/>
    <parent link="cyl6"/>
    <child link="rod6"/>
    <axis xyz="0 0 1"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="sph6" type="revolute">
    <parent link="rod6"/>
    <child link="top6"/>
    <axis xyz="1 0 0"/>
    <limit effort="1" velocity="1"/>
  </joint>
  <joint name="fa6" type="fixed">
    <parent link="top6"/>
    <child link="closedloop6_A_frame"/>
  </joint>
  <joint name="fb6" type="fixed">
    <origin xyz="0.07725424859373681 -0.2377641290737884 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="platform"/>
    <child link="closedloop6_B_frame"/>
  </joint>
</robot>
