# The classes of the ShapeNet Scene protocol (PROTOCOL.md) and where their shapes come from.
# Validated on load (scenegen/manifest.py); SCENEGEN_MANIFEST=path uses another file.
#   id, name, color   label id, class name, label colour (RGB 0-255)
#   size              real-world longest side, metres (objects are scaled to it)
#   synset            ShapeNetCore v2 synset id (folder name under --shapenet-root)
#   paper_instances   ShapeNet models the paper used; also the most models taken from a real source
#   sources           where shapes may come from, in order of preference:
#                     shapenet (--shapenet-root), folder (--assets-dir), procedural (built in)
version: 1
classes:
  - {id: 0, name: background, color: [0, 0, 0]}
  - {id: 1, name: table,    color: [255, 0, 0],     size: 1.0, synset: "04379243", paper_instances: 508,
     sources: [shapenet, folder, procedural]}
  - {id: 2, name: monitor,  color: [0, 255, 0],     size: 0.4, synset: "03211117", paper_instances: 95,
     sources: [shapenet, folder, procedural]}
  - {id: 3, name: bottle,   color: [0, 0, 255],     size: 0.2, synset: "02876657", paper_instances: 110,
     sources: [shapenet, folder, procedural]}
  - {id: 4, name: mug,      color: [255, 255, 0],   size: 0.2, synset: "03797390", paper_instances: 65,
     sources: [shapenet, folder, procedural]}
  - {id: 5, name: can,      color: [255, 0, 255],   size: 0.2, synset: "02946921", paper_instances: 25,
     sources: [shapenet, folder, procedural]}
  - {id: 6, name: keyboard, color: [0, 255, 255],   size: 0.4, synset: "03085013", paper_instances: 36,
     sources: [shapenet, folder, procedural]}
  - {id: 7, name: cap,      color: [188, 0, 0],     size: 0.3, synset: "02954340", paper_instances: 23,
     sources: [shapenet, folder, procedural]}
