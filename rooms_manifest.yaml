# The classes of the room protocol (`scenegen render --protocol rgbd-scenes`): RGB-D Scenes v2's nine
# object classes and background, numbered as DA-RNN's code numbers them (background 0; v2's labels 1-9 kept),
# coloured as scenegen.layouts.rgbd_scenes_v2 colours them. Fields as in assets_manifest.yaml; `synset` only
# where ShapeNetCore v2 has the class (no cereal box there). Background holds the room itself (floor, walls,
# ceiling), built procedurally; its `size` is unused. SCENEGEN_ROOMS_MANIFEST=path uses another file.
version: 1
classes:
  - {id: 0, name: background,   color: [255, 255, 255], size: 6.0, paper_instances: 200, sources: [procedural]}
  - {id: 1, name: bowl,         color: [255, 0, 0],     size: 0.18, synset: "02880940", paper_instances: 186,
     sources: [shapenet, folder, procedural]}
  - {id: 2, name: cap,          color: [0, 255, 0],     size: 0.28, synset: "02954340", paper_instances: 56,
     sources: [shapenet, folder, procedural]}
  - {id: 3, name: cereal_box,   color: [0, 0, 255],     size: 0.30, paper_instances: 40, sources: [folder, procedural]}
  - {id: 4, name: coffee_mug,   color: [255, 255, 0],   size: 0.13, synset: "03797390", paper_instances: 214,
     sources: [shapenet, folder, procedural]}
  - {id: 5, name: coffee_table, color: [255, 0, 255],   size: 1.10, synset: "04379243", paper_instances: 100,
     sources: [folder, procedural]}
  - {id: 6, name: office_chair, color: [0, 255, 255],   size: 1.05, synset: "03001627", paper_instances: 100,
     sources: [shapenet, folder, procedural]}
  - {id: 7, name: soda_can,     color: [128, 0, 0],     size: 0.123, synset: "02946921", paper_instances: 108,
     sources: [shapenet, folder, procedural]}
  - {id: 8, name: sofa,         color: [0, 128, 0],     size: 2.0, synset: "04256520", paper_instances: 100,
     sources: [shapenet, folder, procedural]}
  - {id: 9, name: table,        color: [0, 0, 128],     size: 1.0, synset: "04379243", paper_instances: 100,
     sources: [shapenet, folder, procedural]}
