// vmdm train: fit vMDM (v) or MDM (x0) on prepared training data. See vmdm/diffusion/trainer.h.
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <memory>

#include "commands.h"
#include "vmdm/diffusion/distributed.h"
#include "vmdm/diffusion/trainer.h"
#include "vmdm/io/atomic_file.h"
#include "vmdm/runtime.h"

namespace vmdm::cli {

void add_train_command(CLI::App& app) {
    auto c = std::make_shared<TrainConfig>();
    auto no_geo = std::make_shared<bool>(false);
    auto no_progress = std::make_shared<bool>(false);
    auto labels = std::make_shared<std::string>();
    auto no_overlap = std::make_shared<bool>(false);
    auto stats_json = std::make_shared<std::string>();
    auto no_plot = std::make_shared<bool>(false);
    CLI::App* cmd = app.add_subcommand("train", "Train the Transformer denoiser on a training-data .npz from `vmdm prepare`.");
    cmd->footer(
        "Writes RUN_DIR/checkpoint.pt (every --checkpoint-every steps and at the end; weights, optimizer, config,\n"
        "normalisation, vocabularies), RUN_DIR/log.jsonl (every loss term of every step) and RUN_DIR/loss.png.\n"
        "--resume continues RUN_DIR/checkpoint.pt up to --steps; the loss curve matches an uninterrupted run.\n"
        "--distributed: one rank of a data-parallel job; the launcher sets MASTER_ADDR, MASTER_PORT, RANK, WORLD_SIZE,\n"
        "LOCAL_RANK (torchrun, srun, a Kubernetes job), e.g. two processes on one machine:\n"
        "  for r in 0 1; do MASTER_ADDR=127.0.0.1 MASTER_PORT=29500 WORLD_SIZE=2 RANK=$r LOCAL_RANK=$r LOCAL_WORLD_SIZE=2 \\\n"
        "    vmdm train --distributed --global-batch 64 --data bandai.npz --out runs/dp & done; wait\n"
        "--batch is per rank (global batch = batch x world size) unless --global-batch is given; see README 'Running on a cluster'.\n"
        "Example: vmdm train --data bandai.npz --out runs/jp_v --rep jp --objective v --steps 2000");
    cmd->add_option("--data", c->data, "training-data .npz")->required()->check(CLI::ExistingFile);
    cmd->add_option("--out", c->out_dir, "run directory")->required();
    cmd->add_option("--rep", c->representation, "jp, rp6jr, rpqjr, rpajr, rpejr or rpmjr")->capture_default_str();
    cmd->add_option("--objective", c->objective, "v (vMDM), x0 (MDM) or eps")->capture_default_str();
    cmd->add_option("--weighting", c->weighting, "loss weight per timestep: paper (alpha_bar for v), none, min-snr")->capture_default_str();
    cmd->add_flag("--no-geo-loss", *no_geo, "train without the position, velocity and foot-contact losses (paper's w/o L_g)");
    cmd->add_option("--lambda-pos", c->lambda_pos, "weight of the position loss")->capture_default_str()->check(number_in(0));
    cmd->add_option("--lambda-vel", c->lambda_vel, "weight of the velocity loss")->capture_default_str()->check(number_in(0));
    cmd->add_option("--lambda-foot", c->lambda_foot, "weight of the foot-contact loss")->capture_default_str()->check(number_in(0));
    cmd->add_option("--preset", c->preset, "network size: paper (512/8/1024/4), cpu (256/4/512/4), tiny")->capture_default_str();
    cmd->add_option("--latent", c->latent, "override the latent size");
    cmd->add_option("--layers", c->layers, "override the number of Transformer layers");
    cmd->add_option("--ffn", c->ffn, "override the feed-forward size");
    cmd->add_option("--heads", c->heads, "override the number of attention heads");
    cmd->add_option("--dropout", c->dropout, "override the dropout (default 0.1)")->check(number_in(0, 1));
    cmd->add_option("--steps", c->steps, "total optimizer steps")->capture_default_str()->check(number_in(1));
    cmd->add_option("--batch", c->batch, "windows per batch")->capture_default_str()->check(number_in(1));
    cmd->add_option("--lr", c->lr, "Adam learning rate")->capture_default_str()->check(number_in(0, 1e30, true));
    cmd->add_option("--lr-final", c->lr_final, "decay the learning rate linearly to this value (default: constant, as the paper)");
    cmd->add_option("--lr-decay-from", c->lr_decay_from,
                    "with --lr-final: keep --lr up to this step, then decay to --lr-final at --steps (default 0: decay from the start)")
        ->check(number_in(0));
    cmd->add_option("--heldout-every", c->heldout_every,
                    "log the loss on fixed test-split and training windows every N steps (default -1: at each checkpoint; 0: never)")
        ->check(number_in(-1));
    cmd->add_option("--warmup", c->warmup, "raise the learning rate linearly from lr/N to lr over the first N steps (default 0: none)")
        ->check(number_in(0));
    cmd->add_option("--seed", c->seed, "seed of initial weights, batches and noise")->capture_default_str();
    cmd->add_option("--cond-dropout", c->cond_dropout, "probability of dropping all labels together (classifier-free guidance)")->capture_default_str()->check(number_in(0, 1));
    cmd->add_option("--field-dropout", c->field_dropout,
                    "probability of dropping each label field on its own (partial labels such as style without content)")
        ->capture_default_str()->check(number_in(0, 1));
    cmd->add_option("--labels", *labels, "comma-separated label fields to condition on (default: all in the data; 'none': unconditional)");
    cmd->add_option("--max-windows", c->max_windows, "use only the first N training windows");
    cmd->add_option("--checkpoint-every", c->checkpoint_every, "steps between checkpoints (0: only at the end)")->capture_default_str()->check(number_in(0));
    cmd->add_option("--precision", c->precision,
                    "fp32, or bf16: matrix products in bfloat16 with fp32 master weights and accumulation (autocast)")
        ->check(CLI::IsMember({"fp32", "bf16"}))
        ->capture_default_str();
    cmd->add_option("--device", c->device, "cpu or cuda (where LibTorch has CUDA)")->capture_default_str();
    cmd->add_option("--ema", c->ema_decay,
                    "decay of the weights' moving average that sampling uses (0: off, sample the optimizer's weights)")
        ->capture_default_str()->check(number_in(0, 0.999999));
    cmd->add_option("--ema-also", c->ema_also,
                    "comma-separated further decays whose averages the checkpoint also keeps (a decay sweep from one run; "
                    "`vmdm export --ema D` writes one)")
        ->delimiter(',')
        ->check(number_in(0, 0.999999, true));
    cmd->add_flag("--contact-channels", c->contact_channels,
                  "the model also predicts foot contacts (4 channels; `vmdm sample --predicted-contacts` locks on them)");
    cmd->add_flag("--mirror", c->mirror, "add left-right mirrored copies of the training windows (sided labels swapped)");
    cmd->add_flag("--resume", c->resume, "continue the run in --out from its checkpoint");
    cmd->add_option("--init", c->init,
                    "fine-tune: start from this trained model's network, weights and normalisation (fresh optimizer, step 0); "
                    "with --contact-channels, a model without them grows them, zero-initialised")
        ->check(CLI::ExistingFile);
    cmd->add_flag("--distributed", c->distributed,
                  "data-parallel training over the ranks the launcher environment describes (Gloo on CPU, NCCL on CUDA)");
    cmd->add_option("--global-batch", c->global_batch, "--distributed: windows per step over all ranks (split evenly; default batch x world size)");
    cmd->add_option("--dist-backend", c->dist_backend, "--distributed: auto, gloo or nccl")
        ->check(CLI::IsMember({"auto", "gloo", "nccl"}))
        ->capture_default_str();
    cmd->add_option("--dist-timeout", c->dist_timeout_s, "--distributed: seconds a collective may wait before the job fails")
        ->capture_default_str()
        ->check(number_in(0, dist::kMaxTimeoutSeconds, true));
    cmd->add_option("--bucket-mb", c->bucket_mb, "--distributed: gradient all-reduce bucket size in MiB")
        ->capture_default_str()
        ->check(number_in(0, dist::kMaxBucketMiB, true));
    cmd->add_flag("--no-overlap", *no_overlap, "--distributed: all-reduce after backward instead of during it (for measurements)");
    cmd->add_option("--stats-json", *stats_json, "write steps/s and the distributed timings of this process to this JSON file");
    cmd->add_flag("--no-progress", *no_progress, "no progress bar");
    cmd->add_flag("--no-plot", *no_plot, "do not draw RUN_DIR/loss.png at the end");
    cmd->callback([c, no_geo, no_progress, labels, no_overlap, stats_json, no_plot] {
        // Ranks sharing a machine share its cores (torchrun sets LOCAL_WORLD_SIZE); VMDM_NUM_THREADS wins.
        int threads = 0;
        if (c->distributed && !std::getenv("VMDM_NUM_THREADS")) threads = dist::threads_per_rank(dist::LaunchEnv::from_environment().local_world_size);
        configure_runtime(threads);
        c->dist_overlap = !*no_overlap;
        c->plot = !*no_plot;
        c->geo_loss = !*no_geo;
        c->progress = !*no_progress;
        c->label_fields.clear();
        std::string rest = *labels;
        while (!rest.empty()) {
            auto comma = rest.find(',');
            c->label_fields.push_back(rest.substr(0, comma));
            rest = comma == std::string::npos ? "" : rest.substr(comma + 1);
        }
        // --resume without a checkpoint in --out starts the run (scripts and kill-restart loops rely on it).
        auto r = train(*c);
        if (!stats_json->empty()) {
            nlohmann::json j = {{"steps_done", r.steps_done}, {"steps_per_second", r.steps_per_second}, {"distributed", r.distributed}};
            const std::string text = j.dump(2) + "\n";
            AtomicFile out(*stats_json);
            out.write(text.data(), text.size());
            out.commit();
        }
        if (c->distributed && r.distributed.value("rank", 0) != 0) return;  // rank 0 reports for the job
        std::cout << "trained " << r.steps_done << " steps at " << r.steps_per_second << " steps/s; final loss";
        for (const auto& [k, v] : r.last_losses) std::cout << " " << k << " " << v;
        std::cout << "\ncheckpoint: " << r.checkpoint << "\n";
    });
}

}  // namespace vmdm::cli
