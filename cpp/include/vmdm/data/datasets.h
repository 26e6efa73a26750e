// Motion datasets on disk -> clips (Motions on the SMPL skeleton), for `vmdm prepare`.
//
// Sources (`--source`), what `--input` is, and where the labels come from:
//  100style      the release folder: <root>/<Style>/<Style>_<Content>.bvh (60 fps) and
//                <root>/Frame_Cuts.csv (STYLE_NAME, then <Content>_START, <Content>_STOP per content;
//                empty or N/A where a style lacks it). Each file is trimmed to frames
//                [START, STOP) (file frame indices, STOP exclusive) before retargeting; a file
//                without a usable cut is used whole. Labels: style = <Style>, content = <Content>
//                (the release's codes: BR, BW, FR, FW, ID, SR, SW, TR1-3). Preset "100style".
//  bandai-namco  a dataset folder with data/*.bvh, data/*.json ({"content": i, "style": j}) and
//                cfg/content_label.txt, cfg/style_label.txt (line i = name i), or a folder holding
//                several such folders (dataset-1 and dataset-2 unpacked side by side). Labels
//                content and style from the JSON indexed into the cfg files, without the
//                "dataset-N_" prefix; a clip without JSON falls back to its file name
//                dataset-N_<content>_<style>_<id>. Preset "bandai-namco".
//  cmu           a folder (searched recursively) of *.amc files with their *.asf: the ASF named
//                after the subject (02_01.amc -> 02.asf) or the only ASF in the folder; 120 fps.
//                No labels. Preset "cmu".
//  bvh           a .bvh file or a folder searched recursively; --preset is required (a preset
//                name or a .json joint map). Labels from --labels (below).
//  humanml3d     <root>/new_joints/*.npy (or that folder itself): (F, 22, 3) float32 joint
//                positions, 20 fps, Y up, as HumanML3D's scripts write them. Position-only clips
//                (no rotations). Labels from --labels, else none.
//  humanact12    humanact12poses.pkl (or its folder): converted by the Python package
//                (python3 -m vmdm.datasets humanact12, a restricted unpickler that admits only
//                numpy arrays and plain builtins) into a motion collection .npz, then read here.
//                Labels: action (the 12 HumanAct12 action names). 20 fps.
//  smpl-npz      an .npz file or a folder searched recursively: AMASS-style files with `poses`
//                (F, 156 | 72 | 66 | 165) axis-angle (SMPL-H, SMPL, body only, SMPL-X), `trans` (F, 3)
//                and `mocap_framerate` (or `mocap_frame_rate`, `fps`); or vMDM motion files
//                (motion_io.h). Body joints 0-21 are kept; SMPL's hand joints 22-23 are taken
//                from 72-value poses and set to the identity otherwise. AMASS is Z up: with
//                up = auto (the default) AMASS-style files are turned to vMDM's Y up by
//                (x, y, z) -> (x, z, -y), i.e. the rotation C = Rx(-90 deg) applied to the root
//                rotation (R_root' = C R_root) and to the pelvis position (trans' = C (trans +
//                rest_pelvis), since AMASS's trans moves the body whose pelvis rests at
//                rest_pelvis); vMDM motion files are already Y up. Labels: a motion file's own,
//                else from --labels.
//  --labels FILE.json: {"<clip stem>": {"field": "value", ...}} or {"<clip stem>": "value"}
//  (short for {"action": "value"}); the stem is the file name without extension (a path relative
//  to --input without extension also matches).
#pragma once
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/data/prepare.h"

namespace vmdm {

// The names `--source` accepts, in the order shown to users.
const std::vector<std::string>& prepare_source_names();

enum class UpAxis { Auto, Y, Z };
UpAxis up_axis_from_name(const std::string& name);  // "auto", "y", "z"

struct SourceOptions {
    std::string source;
    std::string input;
    std::string preset;              // retargeting preset for the BVH/AMC sources ("" = the source's own)
    std::string labels_file;         // optional --labels JSON
    UpAxis up = UpAxis::Auto;        // smpl-npz
    double humanml3d_fps = 20.0;
    double humanact12_fps = 20.0;
    std::string python = "/usr/bin/python3";  // humanact12: interpreter that runs vmdm.datasets
    std::string python_path;         // humanact12: directory holding the vmdm package (prepended to PYTHONPATH)
};

// One unit of work: a file to read (and retarget). load() throws on failure; it returns several
// motions where one file holds several clips.
struct ClipJob {
    std::string name;
    std::function<std::vector<Motion>()> load;
};

// Finds the clips of a source. Throws std::invalid_argument for an unknown source (listing the
// valid ones), a missing path or a folder with nothing to read (naming it).
std::vector<ClipJob> discover_clips(const SourceOptions& options);

// Reads every job, feeds the clips to a DatasetBuilder, writes `out_path` and returns the summary
// (elapsed_seconds set). Files that fail to load are skipped with their error as the reason.
// progress: draw a progress bar on stderr. threads: clips processed in parallel (0 = the CPUs
// available); LibTorch's intra-op pool is set to 1 thread meanwhile (restored after), as these
// small tensor ops run fastest that way. The output is the same for any thread count.
PrepareSummary prepare_dataset(const SourceOptions& source, const PrepareOptions& options, const std::string& out_path,
                               bool progress = true, int threads = 0);

// --- readers used by the sources (public for tests and the Python bindings) ---

// An AMASS-style or vMDM motion .npz (see smpl-npz above).
Motion load_smpl_npz(const std::string& path, UpAxis up = UpAxis::Auto);
// A HumanML3D new_joints .npy: (F, 22, 3) or (F, 66).
Motion load_humanml3d_joints(const std::string& path, double fps = 20.0);

struct FrameCut {
    int start = 0, stop = 0;  // [start, stop) in file frames
};
// Frame_Cuts.csv -> style -> content -> cut (contents with empty or N/A cells are left out).
std::map<std::string, std::map<std::string, FrameCut>> read_100style_frame_cuts(const std::string& csv_path);
// A label file: one name per line (trailing spaces and CR removed, empty lines kept as "").
std::vector<std::string> read_name_list(const std::string& path);
// The --labels file (see above): stem -> labels.
std::map<std::string, std::map<std::string, std::string>> read_labels_file(const std::string& path);

}  // namespace vmdm
