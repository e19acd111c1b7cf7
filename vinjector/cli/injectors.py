"""``vinjector injectors``: the named injector presets."""

from __future__ import annotations

from vinjector.cli._common import print_json, table


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        "injectors", help="list the injector presets",
        description="List the named injector presets that --injector, a parameter file's "
        "preset = \"NAME\" and InjectorParameters.preset(NAME) take.")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.set_defaults(func=run)


def run(args) -> int:
    from vinjector.physics.presets import preset_info, preset_names

    infos = [preset_info(name) for name in preset_names()]
    if args.json:
        print_json([info.to_dict() for info in infos])
        return 0
    # validated: the kind before the validation's details ("measured", "plausible, not
    # validated"); --json has the whole text.
    print(table(["name", "rail bar", "energizing us", "drive", "validated", "description"],
                [(i.name, "%g-%g" % i.rail_pressure_range_bar,
                  "%g-%g" % i.energizing_time_range_us, i.drive,
                  i.validation.split(":")[0], i.description)
                 for i in infos]))
    return 0
