// From clips (Motions) to a training-data .npz: resampling, canonicalised windows, foot contacts,
// a train/test split by clip, label vocabularies and a summary of what was read and written.
//
// Steps, per clip:
//  1. resample to PrepareOptions::fps: joint rotations by slerp on unit quaternions (the shorter
//     arc), trans and (position-only clips) joint positions linearly. The resampled clip spans the
//     same time: frame k is at time k / fps_out, for every k with k / fps_out <= (F - 1) / fps_in.
//  2. windows of `window` frames starting every `stride` frames: floor((F - W) / stride) + 1 of them;
//     a clip shorter than one window is skipped (the summary says so and why).
//  3. each window canonicalised with vmdm::canonicalize (SPEC §3: frame-0 pelvis at x = z = 0,
//     frame 0 facing +Z, floor y = 0 at the lowest foot joint over the window); its joint
//     positions by FK of the canonical poses. Position-only clips use canonicalize_positions.
//  4. foot contacts for joints 7, 8, 10, 11 (left/right ankle, left/right foot) per window frame,
//     by the project's one contact rule (geometry/contacts.h: low above the window floor and
//     vertically still), the same rule as the foot-skating metric and foot locking.
// Then over all clips:
//  5. split by clip: the clips that gave windows are shuffled with `seed` (a fixed mt19937_64 and
//     Fisher-Yates, so the split is the same on every platform) and round(test_fraction * clips)
//     of them (at least one when test_fraction > 0 and there are two clips or more) go to test.
//     No clip has windows in both splits.
//  6. label vocabularies: for every label field any clip has, the sorted unique values; a clip
//     without the field gets the value "none". Each window carries its clip's id per field.
//
// Output keys (numpy: np.load(path)), N windows, W frames, J joints (24 SMPL, 22 HumanML3D), C clips:
//   format       ()           str      "vmdm.training-data"
//   poses        (N, W, J, 3) float32  canonical local axis-angle; (N, W, 0, 3) for position-only data
//   trans        (N, W, 3)    float32  canonical pelvis position (position-only data: pelvis joint)
//   positions    (N, W, J, 3) float32  canonical joint positions
//   contacts     (N, W, 4)    uint8    1 = in contact, joints 7, 8, 10, 11 in that order
//   split        (N,)         uint8    0 train, 1 test
//   clip         (N,)         int32    index into clip_names (clips that gave windows, in input order)
//   start        (N,)         int32    first frame of the window in its resampled clip
//   label_<f>    (N,)         int32    id into vocab_<f>, one pair per label field f (e.g. content, style)
//   vocab_<f>    (K,)         str      sorted unique values of field f
//   clip_names   (C,)         str      source of each clip that gave windows (Motion::source)
//   clip_split   (C,)         uint8    split of each of those clips
//   clip_source  (C,)         int32    index into source_names: the prepared file or input each clip came from
//   source_names (S,)         str      "source:input" of prepare, one per input (vmdm merge: all of its inputs')
//   fps          ()           float64
//   window       ()           int64
//   stride       ()           int64
//   skeleton     ()           str      "smpl24" or "humanml22"
//   meta         ()           str      JSON: sources, options, contact thresholds, command, summary
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "vmdm/data/motion.h"
#include "vmdm/geometry/contacts.h"

namespace vmdm {

struct PrepareOptions {
    double fps = 30.0;
    int window = 64;
    int stride = 16;
    double test_fraction = 0.1;
    uint64_t seed = 0;
    FootContactRule contact;
    // Free text recorded in `meta` (the CLI stores its command line and the sources).
    std::string command;
    std::vector<std::string> sources;
};

struct SkippedClip {
    std::string source;
    std::string reason;
};

struct PrepareSummary {
    int clips_read = 0;                 // clips handed to the pipeline (and files that failed to load)
    int clips_used = 0;                 // clips that gave at least one window
    int clips_train = 0, clips_test = 0;
    std::vector<SkippedClip> skipped;   // clips or files left out, with the reason
    int64_t windows_train = 0, windows_test = 0;
    int64_t frames = 0;                 // frames of the used clips at the target fps
    double seconds = 0;                 // their duration
    double elapsed_seconds = 0;         // wall time of the pipeline (set by the caller that times it)
    std::map<std::string, std::vector<std::string>> vocabularies;
};
// A human-readable report (several lines; skipped clips listed with their reasons, the first 20).
std::string format_summary(const PrepareSummary& s);

// The output file in memory (arrays as written; see the key list above).
struct TrainingData {
    int64_t num_windows = 0;
    int window = 64;
    int stride = 16;
    int num_joints = 24;
    bool rotations = true;              // false for position-only data (poses has 0 joints)
    double fps = 30.0;
    std::vector<float> poses;           // N * W * J * 3 (empty when !rotations)
    std::vector<float> trans;           // N * W * 3
    std::vector<float> positions;       // N * W * J * 3
    std::vector<uint8_t> contacts;      // N * W * 4
    std::vector<uint8_t> split;         // N
    std::vector<int32_t> clip;          // N
    std::vector<int32_t> start;         // N
    std::map<std::string, std::vector<int32_t>> labels;       // field -> N ids
    std::map<std::string, std::vector<std::string>> vocab;    // field -> sorted values
    std::vector<std::string> clip_names;
    std::vector<uint8_t> clip_split;
    std::vector<int32_t> clip_source;   // C (may be empty in files written before merging existed)
    std::vector<std::string> source_names;
    std::string meta;                   // JSON text
};

// --- building blocks (each tested on its own) ---

// Resampled copy of a clip at `fps` (see step 1). Positions are resampled only for position-only
// clips; for clips with poses they are cleared (recompute by FK).
Motion resample_motion(const Motion& m, double fps);
// Window start frames for a clip of `frames` frames: 0, stride, ... while start + window <= frames.
std::vector<int> window_starts(int frames, int window, int stride);
// Split flags (0 train, 1 test) for `clips` clips (step 5).
std::vector<uint8_t> split_by_clip(int clips, double test_fraction, uint64_t seed);

// One clip after steps 1-4: its windows, ready to append. process_clip is thread-safe (it only
// reads its arguments), so clips can be processed in parallel and appended in order.
struct ProcessedClip {
    std::string name;
    std::map<std::string, std::string> labels;
    std::string skip_reason;            // non-empty: the clip gave no windows, and why
    int num_joints = 24;
    bool rotations = true;
    int frames = 0;                     // after resampling
    int64_t num_windows = 0;
    std::vector<float> poses, trans, positions;
    std::vector<uint8_t> contacts;
    std::vector<int32_t> starts;
};
ProcessedClip process_clip(const Motion& clip, const PrepareOptions& options);

// Accumulates clips one at a time (so a dataset is never held in memory twice), then finishes
// with the split and the vocabularies. Clips must all have the same joint count and kind
// (rotations or positions only) as the first clip that gave windows; one that does not fit is
// skipped with the reason.
class DatasetBuilder {
public:
    explicit DatasetBuilder(PrepareOptions options);
    // Processes one clip (process_clip + add). Returns the number of windows it gave (0: skipped,
    // reason in the summary).
    int add_clip(const Motion& clip);
    // Appends a processed clip (or records why it was skipped).
    int add(ProcessedClip clip);
    // Records a clip or file that could not even be loaded.
    void skip(const std::string& source, const std::string& reason);
    // Split, vocabularies, meta. Throws std::runtime_error when no clip gave a window.
    TrainingData finish();
    const PrepareSummary& summary() const { return summary_; }
    const PrepareOptions& options() const { return options_; }

private:
    struct ClipRecord {
        std::string name;
        std::map<std::string, std::string> labels;
        int64_t first_window = 0, num_windows = 0;
    };
    PrepareOptions options_;
    PrepareSummary summary_;
    TrainingData data_;
    std::vector<ClipRecord> clips_;
    bool kind_known_ = false;
};

// All of the above for clips already in memory.
TrainingData prepare_training_data(const std::vector<Motion>& clips, const PrepareOptions& options,
                                   PrepareSummary* summary = nullptr);

// Several prepared files as one (`vmdm merge`). They must agree on frame rate, window length, joint
// count and kind (rotations or positions only). Label vocabularies are merged by name: the union of
// the fields, each the sorted union of the values; a part without a field gets "none" for it (the
// trainer reads "none" as "no label"). Windows, clips and each clip's split are kept in input order,
// with the clip's provenance (clip_source / source_names). `names` label the parts in the meta.
TrainingData merge_training_data(const std::vector<TrainingData>& parts, const std::vector<std::string>& names);

// Left-right mirrored copies of the training windows (split 0), appended to `data` with the same
// clip and start (geometry/mirror.h): poses and trans mirrored and positions by FK of them
// (rotation data), or positions mirrored (position-only data); contacts swapped left <-> right;
// labels kept, except that a label naming a side takes its mirror's (mirrored_label_ids: a
// mirrored walk-turn-left is a walk-turn-right). Test windows are not copied. Returns the number
// of windows added.
int64_t append_mirrored_training_windows(TrainingData& data);

// For each entry of a label vocabulary, the id of its mirror image: the entry with every "left"
// and "right" swapped ("walk-turn-left" <-> "walk-turn-right") where the vocabulary has it, else
// the entry itself.
std::vector<int32_t> mirrored_label_ids(const std::vector<std::string>& vocab);

// Writes the keys above (atomic; entries stored uncompressed: quick to write and to read back).
void save_training_data(const std::string& path, const TrainingData& data);
// Reads a file written by save_training_data (for training and `vmdm info`).
TrainingData load_training_data(const std::string& path);

}  // namespace vmdm
