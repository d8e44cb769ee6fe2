<?xml version="1.0" encoding="UTF-8"?>
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2" date="2026-12-14" time="00:00:00">
  <Units>
    <Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="radians" directionUnit="radians"/>
  </Units>
  <CoordinateSystem name="3763" epsgCode="3763"/>
  <Project name="rail_localization"/>
  <Alignments name="rail_localization">
    <Alignment name="DL1" oid="DL1-oid" length="3180.0" staStart="10000.0">
      <CoordGeom>
        <Line length="150.0"><Start>165000.0 -41000.0</Start><End>165129.90381056766 -40925.0</End></Line>
        <Spiral length="80.0" radiusStart="INF" radiusEnd="600.0" rot="ccw" spiType="clothoid"><Start>165129.90381056766 -40925.0</Start><PI>165176.1025894467 -40898.32712257795</PI><End>165200.04366393306 -40886.556886144994</End></Spiral>
        <Curve rot="ccw" radius="600.0" length="350.0"><Start>165200.04366393306 -40886.556886144994</Start><Center>165464.76188230235 -41425.00304395781</Center><End>165540.4008235731 -40829.78984638618</End></Curve>
        <Spiral length="80.0" radiusStart="600.0" radiusEnd="INF" rot="ccw" spiType="clothoid"><Start>165540.4008235731 -40829.78984638618</Start><PI>165566.86594602137 -40833.15300071602</PI><End>165619.220548275 -40843.38848716018</End></Spiral>
        <Line length="300.0"><Start>165619.220548275 -40843.38848716018</Start><End>165913.64661314178 -40900.94969221245</End></Line>
        <Spiral length="60.0" radiusStart="INF" radiusEnd="450.0" rot="cw" spiType="clothoid"><Start>165913.64661314178 -40900.94969221245</Start><PI>165952.91256483202 -40908.626307045575</PI><End>165972.76140666823 -40911.14867279295</End></Spiral>
        <Curve rot="cw" radius="450.0" length="250.0"><Start>165972.76140666823 -40911.14867279295</Start><Center>166029.49061262127 -40464.73877461423</Center><End>166216.73649886943 -40873.93185628002</End></Curve>
        <Spiral length="60.0" radiusStart="450.0" radiusEnd="INF" rot="cw" spiType="clothoid"><Start>166216.73649886943 -40873.93185628002</Start><PI>166234.93055951095 -40865.60629272112</PI><End>166270.1218903151 -40846.571702794514</End></Spiral>
        <Spiral length="60.0" radiusStart="INF" radiusEnd="500.0" rot="ccw" spiType="clothoid"><Start>166270.1218903151 -40846.571702794514</Start><PI>166305.31166367122 -40827.537955273794</PI><End>166323.44835733433 -40819.09196347219</End></Spiral>
        <Curve rot="ccw" radius="500.0" length="200.0"><Start>166323.44835733433 -40819.09196347219</Start><Center>166534.52575612837 -41272.353843314675</Center><End>166516.61908726356 -40772.67459498614</End></Curve>
        <Curve rot="ccw" radius="800.0" length="200.0"><Start>166516.61908726356 -40772.67459498614</Start><Center>166545.26975744724 -41572.16139231179</Center><End>166715.30596624603 -40790.44041415057</End></Curve>
        <Spiral length="70.0" radiusStart="800.0" radiusEnd="INF" rot="ccw" spiType="clothoid"><Start>166715.30596624603 -40790.44041415057</Start><PI>166738.11031854773 -40795.40070780754</PI><End>166783.2377916228 -40807.3055699817</End></Spiral>
        <Line length="500.0"><Start>166783.2377916228 -40807.3055699817</Start><End>167266.69795091212 -40934.844875217284</End></Line>
        <Spiral length="60.0" radiusStart="INF" radiusEnd="700.0" rot="cw" spiType="clothoid"><Start>167266.69795091212 -40934.844875217284</Start><PI>167305.37848540247 -40945.04900145241</PI><End>167324.92112520259 -40949.31810089656</End></Spiral>
        <Curve rot="cw" radius="700.0" length="300.0"><Start>167324.92112520259 -40949.31810089656</Start><Center>167474.31346803065 -40265.44535841859</Center><End>167622.6303803213 -40949.55214359805</End></Curve>
        <Spiral length="60.0" radiusStart="700.0" radiusEnd="INF" rot="cw" spiType="clothoid"><Start>167622.6303803213 -40949.55214359805</Start><PI>167642.17970822565 -40945.313776116614</PI><End>167680.87623874482 -40935.17047948962</End></Spiral>
        <Line length="400.0"><Start>167680.87623874482 -40935.17047948962</Start><End>168067.80431107312 -40833.74727285375</End></Line>
      </CoordGeom>
      <StaEquation staInternal="12000.0" staAhead="12050.0"/>
      <Profile name="profile">
        <ProfAlign name="design">
          <PVI>10000.0 95.0</PVI>
          <ParaCurve length="200.0">10700.0 103.4</ParaCurve>
          <CircCurve radius="8000.0">11500.0 97.0</CircCurve>
          <ParaCurve length="150.0">12400.0 106.0</ParaCurve>
          <PVI>13180.0 102.88</PVI>
        </ProfAlign>
      </Profile>
      <Cant name="cant" rotationPoint="insideRail">
        <CantStation station="10150.0" appliedCant="0.0"/>
        <CantStation station="10230.0" appliedCant="0.1" curvature="counterClockwise"/>
        <CantStation station="10580.0" appliedCant="0.1" curvature="counterClockwise"/>
        <CantStation station="10660.0" appliedCant="0.0"/>
        <CantStation station="10960.0" appliedCant="0.0"/>
        <CantStation station="11020.0" appliedCant="0.12" curvature="clockwise"/>
        <CantStation station="11270.0" appliedCant="0.12" curvature="clockwise"/>
        <CantStation station="11330.0" appliedCant="0.0"/>
        <CantStation station="11390.0" appliedCant="0.09" curvature="counterClockwise"/>
        <CantStation station="11590.0" appliedCant="0.09" curvature="counterClockwise"/>
        <CantStation station="11790.0" appliedCant="0.06" curvature="counterClockwise"/>
        <CantStation station="11860.0" appliedCant="0.0"/>
        <CantStation station="12360.0" appliedCant="0.0"/>
        <CantStation station="12420.0" appliedCant="0.08" curvature="clockwise"/>
        <CantStation station="12720.0" appliedCant="0.08" curvature="clockwise"/>
        <CantStation station="12780.0" appliedCant="0.0"/>
      </Cant>
    </Alignment>
  </Alignments>
</LandXML>
