//! Profiles: the built-ins load, and every non-physical or misspelt setting is refused with
//! an error naming the file, the line where it can, and the field.

use ppybench::experiment::Profile;

fn err_of(text: &str) -> String {
    match Profile::from_toml(text, "bad.toml") {
        Ok(_) => panic!("profile accepted:\n{text}"),
        Err(err) => format!("{err:#}"),
    }
}

#[test]
fn non_physical_table_one_values_are_refused_by_name() {
    for (key, value) in [
        ("d_m2_per_s", "0.0"),
        ("h_m", "-1e-5"),
        ("r_ohm", "0"),
        ("delta_m", "-3e-8"),
        ("c_f", "0.0"),
        ("cm_m_per_c", "-0.06"),
    ] {
        let msg = err_of(&format!("[actuator]\n{key} = {value}\n"));
        assert!(msg.contains("bad.toml"), "{msg}");
        assert!(msg.contains(&format!("actuator.{key}")), "{msg}");
    }
}

#[test]
fn bounds_must_be_ordered() {
    let msg = err_of("[controller.estimator]\ntheta_min = 10.0\ntheta_max = 1.0\n");
    assert!(msg.contains("bad.toml"), "{msg}");
    assert!(msg.contains("theta_min"), "{msg}");
}

#[test]
fn unknown_keys_name_file_line_and_key() {
    let msg = err_of("name = \"x\"\n\n[actuator]\nr_ohn = 20.0\n");
    assert!(
        msg.contains("bad.toml:3") || msg.contains("bad.toml:4"),
        "{msg}"
    );
    assert!(msg.contains("r_ohn"), "{msg}");
}

#[test]
fn wrong_types_and_bad_signals_are_refused() {
    let msg = err_of("[actuator]\nr_ohm = \"twenty\"\n");
    assert!(msg.contains("bad.toml:2"), "{msg}");
    let msg = err_of("[experiment]\nreference = \"sine:0.5\"\n");
    assert!(msg.contains("experiment.reference"), "{msg}");
    assert!(msg.contains("sine:AMP@FREQ_HZ"), "{msg}");
}

#[test]
fn missing_profile_file_says_what_exists() {
    let err = Profile::load("no-such-profile").unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("no-such-profile"), "{msg}");
    assert!(msg.contains("batch-one"), "{msg}");
}

#[test]
fn builtins_are_the_paper_experiments() {
    let one = Profile::load("batch-one").unwrap();
    assert_eq!(one.experiment.duration_s, 14_400.0);
    assert_eq!(one.plant.sample_rate_hz, 1000.0);
    assert_eq!(one.guard.v_limit, 1.6);
    let two = Profile::load("batch-two").unwrap();
    assert!(two.experiment.reference.contains("2.1@0.2"));
    let npe = Profile::load("non-pe").unwrap();
    assert_eq!(npe.experiment.reference, "sine:2@0.5");
}
