# Each per-target stage's `tritex` command, built once: {name, target, argv, inputs, outputs}. A
# per-target rule runs its item's argv as its shell command; a chunk job (chunks.smk) runs the items
# of its targets in one process, so the files are the same either way. argv holds everything that
# changes what a command writes (it is compared by the params trigger and stamped by chunk jobs);
# what only changes how it runs (--threads, the refusing caps) is added by whoever runs it.


def command(item, subcommand):
    """An item's arguments after its subcommand as shell text, for a per-target rule's params (a
    wildcards-only function); the rule's shell names the subcommand (`tritex SUBCOMMAND {params.command}`)."""
    if item["argv"][0] != subcommand:
        raise WorkflowError(f"{item['name']}: the rule runs tritex {subcommand}, its item {item['argv'][0]}")
    return shlex.join(item["argv"][1:])


def _item(name, target, argv, inputs, outputs):
    return {"name": name, "target": target, "argv": [str(a) for a in argv], "inputs": list(inputs), "outputs": list(outputs)}


def _part(wildcards):
    """A scene part's folder and its item name."""
    return f"results/scenes/{wildcards.scene}/parts/{wildcards.part}", f"{wildcards.scene}/{wildcards.part}"


def normalize_item(name, mesh, out, rotate=(0.0, 0.0, 0.0), source=False):
    outputs = [out, out.removesuffix(".glb") + ".json"]
    argv = ["normalize", mesh, outputs[0], "--transform", outputs[1], "--rotate", *rotate]
    argv += ["--require-appearance"] if source else []
    return _item(name, name, argv + shlex.split(LIMIT_ARGS), [mesh], outputs)


def asset_normalize_item(asset):
    spec = ASSETS[asset]
    return normalize_item(asset, spec.path, f"results/normalized/{asset}.glb", spec.rotate_deg, "source" in spec.roles)


def normalize_wildcards_item(wildcards):
    """An asset's normalization, or a scene part's (wildcards scene, part; never a source)."""
    if "asset" in wildcards.keys():
        return asset_normalize_item(wildcards.asset)
    base, name = _part(wildcards)
    return normalize_item(name, f"{base}/raw.glb", f"{base}/normalized.glb")


def simplify_item(name, mesh, out):
    return _item(name, name, ["simplify", mesh, out, "--faces", CFG["simplify"]["faces"]], [mesh], [out])


def simplify_wildcards_item(wildcards):
    if "asset" in wildcards.keys():
        a = wildcards.asset
        return simplify_item(a, f"results/normalized/{a}.glb", f"results/simplified/{a}.glb")
    base, name = _part(wildcards)
    return simplify_item(name, f"{base}/normalized.glb", f"{base}/simplified.glb")


def features_item(name, mesh, out):
    return _item(name, name, ["features", mesh, out, *shlex.split(FEATURE_ARGS)], [mesh], [out])


def asset_features_item(asset):
    return features_item(asset, f"results/simplified/{asset}.glb", f"results/features/{asset}.h5")


def features_wildcards_item(wildcards):
    """An asset's features, a source's preprocessing variant's (wildcards source, k) or a scene part's."""
    keys = wildcards.keys()
    if "asset" in keys:
        return asset_features_item(wildcards.asset)
    if "part" in keys:
        base, name = _part(wildcards)
        return features_item(name, f"{base}/simplified.glb", f"{base}/features.h5")
    s, k = wildcards.source, wildcards.k
    return features_item(f"{s}/{k}", f"results/augmented/{s}/{k}.glb", f"results/features/augmented/{s}/{k}.h5")


def feature_picture_item(asset):
    features, out = f"results/features/{asset}.h5", f"results/report/features/{asset}.png"
    return _item(asset, asset, ["feature-picture", features, out], [features], [out])


def learned_path(checkpoint, asset):
    return f"results/learned/{checkpoint}/{asset}.h5"


def learned_item(checkpoint, asset, name=None, features=None, out=None):
    """An asset's learned features by one ULRSSM checkpoint (its own folder: an asset of two categories may need
    two), or a scene part's (`name`, its features and output)."""
    features, out = features or f"results/features/{asset}.h5", out or learned_path(checkpoint, asset)
    return _item(name or asset, name or asset, ["learned", features, out, "--checkpoint", checkpoint], [features], [out])


def learned_wildcards_item(wildcards):
    """An asset's learned features, or a scene part's (wildcards scene, part)."""
    if "part" not in wildcards.keys():
        return learned_item(wildcards.checkpoint, wildcards.asset)
    base, name = _part(wildcards)
    return learned_item(wildcards.checkpoint, None, name, f"{base}/features.h5", f"{base}/learned/{wildcards.checkpoint}.h5")


def correspond_item(category, source, target):
    """The map, from the learned files of the category's checkpoint (`LEARNED`) or, without one, the axiomatic channels."""
    files = [f"results/features/{source}.h5", f"results/features/{target}.h5"]
    learned = [learned_path(LEARNED[category], a) for a in (source, target)] if LEARNED[category] else []
    out = f"results/maps/{category}/{source}/{target}.h5"
    argv = ["correspond", *files, out] + descriptor_argv(category, learned)
    return _item(f"{category}/{source}/{target}", target, argv, files + learned, [out])


def descriptor_argv(category, learned):
    """The descriptor arguments of a command that computes a map: the category's checkpoint with its source's
    and target's learned files, or `--learned none` (the axiomatic channels), so no command relies on a default."""
    if not LEARNED[category]:
        return ["--learned", "none"]
    return ["--learned", LEARNED[category], "--learned-source", learned[0], "--learned-target", learned[1]]


def map_picture_item(category, source, target):
    files = [f"results/normalized/{source}.glb", f"results/normalized/{target}.glb", f"results/features/{source}.h5",
             f"results/features/{target}.h5", f"results/maps/{category}/{source}/{target}.h5"]
    out = f"results/report/maps/{category}/{source}/{target}.png"
    return _item(f"{category}/{source}/{target}", target, ["map-picture", *files, out], files, [out])


def transfer_command(method, category, source, name, target, prepared, out, map_file=None, learned_target=None):
    """One transfer onto `prepared` (the target's folder prefix: .glb, .json and features path), with the
    model, the source's files or the map its method needs (`tritex.transfer.methods`) and its method's
    settings (only a head that regresses colours snaps). Without `map_file` a transfer that uses a map
    computes the correspondence itself, from the source's and `learned_target` learned files when the
    category has a checkpoint (`LEARNED`)."""
    m = METHODS[method]
    mesh, frame, features = prepared
    model, source_mesh, source_features = f"results/models/{category}/{source}.pt", f"results/normalized/{source}.glb", f"results/features/{source}.h5"
    argv = ["transfer", model if m.needs_model else source_mesh, mesh, out, "--features", features, "--frame", frame,
            "--method", method, "--align", ALIGN if m.aligns else "none"]
    if m.palette_applies(HEADS[CFG["model"]["head"]]):
        argv += ["--palette", CFG["transfer"]["palette"]]
    inputs = [mesh, frame, features] + ([model] if m.needs_model else [])
    if m.uses_source(ALIGN):
        inputs += [source_mesh, source_features]
        argv += (["--source-mesh", source_mesh] if m.needs_model else []) + ["--source-features", source_features]
    if map_file:
        inputs.append(map_file)
        argv += ["--map", map_file]
    elif m.uses_map(ALIGN):
        learned = [learned_path(LEARNED[category], source), learned_target] if LEARNED[category] else []
        inputs += learned
        argv += descriptor_argv(category, learned)
    return _item(name, target, argv + shlex.split(BAKE_ARGS), inputs, [out])


def transfer_item(method, category, source, target):
    prepared = (f"results/normalized/{target}.glb", f"results/normalized/{target}.json", f"results/features/{target}.h5")
    map_file = f"results/maps/{category}/{source}/{target}.h5" if METHODS[method].uses_map(ALIGN) else None
    return transfer_command(method, category, source, f"{category}/{source}/{target}", target, prepared,
                            result_file(method, category, source, target), map_file)


def transfer_wildcards_item(wildcards):
    """The transfer of a per-target rule's wildcards (`method` only in results/compare/), or a scene part's."""
    if "part" in wildcards.keys():
        base, name = _part(wildcards)
        category, source = scene_part_model(wildcards)
        prepared = (f"{base}/normalized.glb", f"{base}/normalized.json", f"{base}/features.h5")
        return transfer_command(METHOD, category, source, name, name, prepared, f"{base}/textured.glb",
                                learned_target=f"{base}/learned/{LEARNED[category]}.h5")
    check_model(wildcards)
    return transfer_item(wildcards.get("method", METHOD), wildcards.category, wildcards.source, wildcards.target)


def sheet_item(glb, out, name, target):
    return _item(name, target, ["sheet", glb, out], [glb], [out])


def transfer_sheet_item(method, category, source, target):
    return sheet_item(result_file(method, category, source, target), sheet_file(method, category, source, target),
                      f"{category}/{source}/{target}", target)


def evaluate_pair_item(method, category, source, target):
    """The paper's protocol on one result, against its ground truth where there is one."""
    source_mesh, result, frame = f"results/normalized/{source}.glb", result_file(method, category, source, target), f"results/normalized/{target}.json"
    out = evaluation_file(method, category, source, target)
    gt = ground_truth_file(category, source, target)
    argv = ["evaluate-pair", source_mesh, result, out, "--frame", frame] + (["--gt", gt] if gt else [])
    argv += ["--label", category, source, target, method, "--size", CFG["evaluation"]["size"], *shlex.split(EVAL_WEIGHT_ARGS)]
    return _item(f"{category}/{source}/{target}", target, argv, [source_mesh, result, frame] + ([gt] if gt else []), [out])


def evaluate_wildcards_item(wildcards):
    return evaluate_pair_item(wildcards.get("method", METHOD), wildcards.category, wildcards.source, wildcards.target)
