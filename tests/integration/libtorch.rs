//! libtorch links and runs: a small network survives a safetensors round trip bit for bit.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

#[test]
fn safetensors_round_trip_gives_the_same_output() {
    tch::set_num_threads(1);
    tch::manual_seed(7);
    let dir = tempfile::tempdir().expect("temporary directory");
    let path = dir.path().join("net.safetensors");

    let build = |vs: &nn::VarStore| {
        let root = vs.root();
        nn::seq()
            .add(nn::linear(&root / "l1", 9, 16, Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(&root / "l2", 16, 1, Default::default()))
    };
    let trained = nn::VarStore::new(Device::Cpu);
    let net = build(&trained);
    let input = Tensor::randn([5, 9], (Kind::Float, Device::Cpu));
    let expected = net.forward(&input);
    trained.save(&path).expect("save safetensors");

    let mut loaded = nn::VarStore::new(Device::Cpu);
    let net_loaded = build(&loaded);
    // A freshly initialised copy differs before loading: the test can fail.
    assert!(!net_loaded
        .forward(&input)
        .allclose(&expected, 0.0, 0.0, false));
    loaded.load(&path).expect("load safetensors");
    let got = net_loaded.forward(&input);
    assert!(
        got.allclose(&expected, 0.0, 0.0, false),
        "output changed after a round trip"
    );
}
