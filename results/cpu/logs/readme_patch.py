"""At publish: README's hand-written paragraphs after the generated results (lines 156-183 at 24ecf9c)."""
import pathlib
p = pathlib.Path("/work/main/README.md")
s = p.read_text()
a = s.index("Against issue 29's targets:")
b = s.index("14.0-16.5 frames/s in bf16 at 160x120, [KinectFusion](docs/kinfu.md#the-whole-system-network-association-and-map).)\n")
b += len("14.0-16.5 frames/s in bf16 at 160x120, [KinectFusion](docs/kinfu.md#the-whole-system-network-association-and-map).)\n")
new = """How these figures stand against issue 29's targets, what else ran beside the run, and each cell's
seconds: [RUN.md](results/cpu/RUN.md); the run before it (7ba7dab) is in
[results/cpu-7ba7dab](results/cpu-7ba7dab/RUN.md).

Since the run of record (8fe4aaa) the data association on the CPU projects and tests each pixel in one
kernel, its torch path spelling out R p + t instead of a matmul: a projection on a rounding edge may move
by a pixel, in training as in evaluation, so a rerun's numbers may move by float rounding. The rest leaves
the numbers as they are: the sparse map's allocation and label rows run as kernels (the same map on the
test video; the whole system 14.0-16.5 frames/s in bf16 at 160x120,
[KinectFusion](docs/kinfu.md#the-whole-system-network-association-and-map)), `DARNN_CPU_KERNELS=0` is the
one switch of every CPU kernel, the library's `VolumeConfig()` maps sparse as the presets do, and a run
killed twice keeps both killed calls in its provenance.
"""
s = s[:a] + new + s[b:]
p.write_text(s)
