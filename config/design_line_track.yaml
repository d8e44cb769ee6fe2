# The bundled design line (a LandXML 1.2 file written by
# rail_localization.design.generate.bundled_spec) as a track file: the wrapper form.
# EPSG:3763 (ETRS89 / PT-TM06) has no vertical datum, so N is given explicitly.
alignment:
  file: design_line.xml
  alignment: DL1
  geoid_undulation: 55.0   # m, ellipsoidal = orthometric + N
  rail_head_distance: 1.5  # m
  cant_pivot: low_rail
