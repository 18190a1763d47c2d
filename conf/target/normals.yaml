# Ray-cast normals/depth target (DESIGN.md "Image encodings"): exact first hit of the metaball surface.
kind: normals
iso_level: 0.5
method: exact        # exact | march (see fluidgan.render.raycast)
