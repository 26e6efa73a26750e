// vmdm retarget: one BVH or ASF/AMC clip onto SMPL-24, written as .npz or .bvh, with a quality report.
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/data/motion_io.h"
#include "vmdm/data/retarget.h"
#include "vmdm/io/asf_amc.h"
#include "vmdm/io/bvh.h"
#include "vmdm/runtime.h"

namespace fs = std::filesystem;

namespace vmdm::cli {

void add_retarget_command(CLI::App& app) {
    struct Args {
        std::string input, asf, preset, out;
        double length_scale = 0;
    };
    auto a = std::make_shared<Args>();
    CLI::App* cmd = app.add_subcommand("retarget", "Retarget a BVH (or CMU AMC + ASF) clip onto the SMPL-24 skeleton.");
    cmd->footer("Presets (joint maps, data files): " + [] {
        std::string s;
        for (const auto& n : preset_names()) s += (s.empty() ? "" : ", ") + n;
        return s;
    }() + "\nor a path to your own .json (copy presets/retarget/generic.json).\n"
          "The report: mean angle between source and SMPL bone directions per limb, girdle fits, flips, foot contact.");
    cmd->add_option("--input", a->input, "source .bvh or .amc")->required()->check(CLI::ExistingFile);
    cmd->add_option("--asf", a->asf, "skeleton .asf for an .amc input")->check(CLI::ExistingFile);
    cmd->add_option("--preset", a->preset, "joint-map preset name or .json")->required();
    cmd->add_option("--out", a->out, "output .npz (motion file) or .bvh (SMPL skeleton)")->required();
    cmd->add_option("--length-scale", a->length_scale, "BVH: metres per file unit (default: detect cm/m/mm)")->check(number_in(0, 1e6, true));
    cmd->callback([a] {
        configure_runtime();
        const auto ext = fs::path(a->out).extension().string();
        if (ext != ".npz" && ext != ".bvh") throw std::invalid_argument("--out must end in .npz or .bvh, got '" + a->out + "'");
        const bool amc = fs::path(a->input).extension() == ".amc";
        if (amc && a->asf.empty()) throw std::invalid_argument("an .amc input needs --asf FILE.asf");
        auto preset = RetargetPreset::load(a->preset);
        SourceMotion src = amc ? read_asf_amc(a->asf, a->input)
                               : read_bvh(a->input, a->length_scale > 0 ? std::optional<double>(a->length_scale) : std::nullopt);
        auto motion = retarget_to_smpl(src, preset);
        if (ext == ".npz") save_motion_npz(a->out, motion);
        else write_bvh_smpl(a->out, motion.poses, motion.trans, motion.fps);
        auto r = evaluate_retarget(src, motion, preset);
        std::cout << "retargeted " << motion.num_frames << " frames at " << motion.fps << " fps with preset " << preset.name
                  << " (root scale " << r.scale << ")\n";
        std::cout << "bone-direction error (deg, mean over frames):";
        for (const auto& [k, v] : r.limb_angle_deg) std::cout << " " << k << " " << v;
        std::cout << "\ngirdle fits (deg; rest-shape differences):";
        for (const auto& [k, v] : r.girdle_angle_deg) std::cout << " " << k << " " << v;
        std::cout << "\nlargest rotation step " << r.max_step_deg << " deg (source " << r.source_max_step_deg << "); added "
                  << r.max_excess_step_deg << " deg\nfoot height error in contact frames (p95) " << r.contact_height_error_p95_m * 100
                  << " cm over " << r.contact_fraction * 100 << "% of foot-frames\nwrote " << a->out << "\n";
    });
}

}  // namespace vmdm::cli
