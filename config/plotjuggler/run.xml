<?xml version='1.0' encoding='UTF-8'?>
<!-- preisach_ff: one run (channel "actuator", as config/demo.yaml names it).
     plotjuggler -n -d build/demo/demo.mcap -l config/plotjuggler/run.xml
     Series names follow PlotJuggler's ROS 2 parsers: JointState as <topic>/<name>/position,
     DiagnosticArray as /diagnostics/<hardware_id>/<status name>/<key>. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="preisach_ff run">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.34;0.33;0.33">
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="r, y, y* over time">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/reference/actuator/position" color="#1f77b4"/>
        <curve name="/output/actuator/position" color="#d62728"/>
        <curve name="/compensator/state/actuator/model_output/position" color="#2ca02c"/>
       </plot>
      </DockArea>
      <DockArea name="r - y (and e = r - y*)">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="0.05" bottom="-0.05"/>
        <limitY/>
        <curve name="r - y" color="#9467bd"/>
        <curve name="/compensator/state/actuator/error/position" color="#8c564b"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="command u">
       <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="/compensator/state/actuator/command/position" color="#ff7f0e"/>
       </plot>
      </DockArea>
      <DockArea name="y-u loop">
       <plot mode="XYPlot" style="Lines" flip_x="false" flip_y="false">
        <range left="-1" right="1" top="1" bottom="-1"/>
        <limitY/>
        <curve name="y(u)" curve_x="/compensator/state/actuator/command/position" curve_y="/output/actuator/position" color="#17becf"/>
       </plot>
      </DockArea>
     </DockSplitter>
     <DockSplitter orientation="|" count="2" sizes="0.5;0.5">
      <DockArea name="lost samples (/diagnostics)">
       <plot mode="TimeSeries" style="LinesAndDots" flip_x="false" flip_y="false">
        <range left="0" right="1" top="1" bottom="0"/>
        <limitY/>
        <curve name="/diagnostics//compensator/compensator: messages/lost" color="#d62728"/>
        <curve name="/diagnostics//plant_simulator/plant_simulator: messages/lost" color="#ff7f0e"/>
        <curve name="/diagnostics//recorder/recorder: messages/lost./output" color="#7f7f7f"/>
       </plot>
      </DockArea>
      <DockArea name="lateness p99, ms (/diagnostics)">
       <plot mode="TimeSeries" style="LinesAndDots" flip_x="false" flip_y="false">
        <range left="0" right="1" top="10" bottom="0"/>
        <limitY/>
        <curve name="/diagnostics//compensator/compensator: messages/late_ms_p99" color="#1f77b4"/>
        <curve name="/diagnostics//plant_simulator/plant_simulator: messages/late_ms_p99" color="#2ca02c"/>
       </plot>
      </DockArea>
     </DockSplitter>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <customMathEquations>
  <snippet name="r - y">
   <global></global>
   <function>return value - v1</function>
   <linked_source>/reference/actuator/position</linked_source>
   <additional_sources>
    <v1>/output/actuator/position</v1>
   </additional_sources>
  </snippet>
 </customMathEquations>
 <snippets/>
</root>
